"""Setting a study up: creating it with its datasets, opening it, adding gaits as stimuli."""

from __future__ import annotations

import math
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field

from sqlalchemy.orm import Session

from service.core.gait.gait import Gait
from service.core.study.design import (
    DEFAULT_ITEMS,
    AttentionCheck,
    Item,
    default_attention_check,
)
from service.db.models.study import Study, StudyStatus
from service.db.repositories import study as study_repo
from service.errors import Conflict, NotFound, Unprocessable

__all__ = [
    "DEFAULT_CONSENT",
    "DEFAULT_INSTRUCTIONS",
    "DEFAULT_SUBSET_SIZE",
    "DatasetSpec",
    "ImportReport",
    "add_gaits",
    "create_study",
    "set_study_status",
]

SLUG_RULE = re.compile(r"^[a-z0-9][a-z0-9-]{0,63}$")
DEFAULT_SUBSET_SIZE = 6
DEFAULT_CONSENT = (
    "You are invited to take part in a research study on how people perceive walking styles. "
    "You will watch short animations of a walking figure and rate each one. It takes about "
    "10 minutes. Your answers are anonymous and used for research only; you may stop at any time."
)
DEFAULT_INSTRUCTIONS = (
    "Each clip shows a person walking, drawn as a stick figure. Watch the whole clip (you may "
    "replay it), then say how much you agree that the person looks submissive, withdrawn, "
    "dominant and confident, from 'Strongly disagree' to 'Strongly agree'. There are no right "
    "or wrong answers, except in the clearly marked attention checks."
)


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    subset_size: int = DEFAULT_SUBSET_SIZE


@dataclass(frozen=True)
class ImportReport:
    study: str
    dataset: str
    dataset_created: bool
    added: list[str] = field(default_factory=list)
    # After the import: the dataset's gaits and how many each participant is shown.
    n_gaits: int = 0
    subset_size: int = 0

    @property
    def short_dataset(self) -> bool:
        """Fewer gaits than a participant is meant to rate: each rates all of them for now."""
        return self.n_gaits < self.subset_size


def _check_slug(slug: str) -> None:
    if not SLUG_RULE.match(slug):
        raise Unprocessable(
            f"slug {slug!r} is not allowed; use 1-64 lowercase letters, digits and '-', "
            "starting with a letter or digit"
        )


def _check_subset(name: str, subset_size: int) -> None:
    if isinstance(subset_size, bool) or not isinstance(subset_size, int) or subset_size < 1:
        raise Unprocessable(f"dataset {name!r} has subset_size {subset_size!r}; need >= 1")


def create_study(
    session: Session,
    *,
    slug: str,
    title: str,
    datasets: Sequence[DatasetSpec] = (),
    description: str = "",
    consent_text: str = DEFAULT_CONSENT,
    instructions_text: str = DEFAULT_INSTRUCTIONS,
    items: Sequence[Item] = DEFAULT_ITEMS,
    attention_checks: Sequence[AttentionCheck] | None = None,
    abandon_after_s: int = 30 * 60,
    completion_code: str | None = None,
    prolific_completion_url: str | None = None,
    status: str = StudyStatus.DRAFT.value,
) -> Study:
    """Create a study. ``attention_checks=None`` gives one default check ("choose 'Agree'")."""
    _check_slug(slug)
    if status not in {s.value for s in StudyStatus}:
        raise Unprocessable(f"status is {status!r}; allowed: {[s.value for s in StudyStatus]}")
    if abandon_after_s <= 0:
        raise Unprocessable(f"abandon_after_s is {abandon_after_s}; need > 0")
    if not items:
        raise Unprocessable("a study needs at least one item")
    names = [d.name for d in datasets]
    if len(set(names)) != len(names):
        raise Unprocessable(f"dataset names must be unique; received {names}")
    for spec in datasets:
        _check_subset(spec.name, spec.subset_size)
    if study_repo.get_study(session, slug) is not None:
        raise Conflict(f"a study with slug {slug!r} already exists")
    checks = [default_attention_check(items)] if attention_checks is None else attention_checks
    item_names = {item.name for item in items}
    for check in checks:
        unknown = sorted(set(check.expected) - item_names)
        if unknown:
            raise Unprocessable(f"attention check expects unknown items {unknown}")
    study = Study(
        slug=slug,
        title=title,
        description=description,
        status=status,
        consent_text=consent_text,
        instructions_text=instructions_text,
        items=[item.to_json() for item in items],
        attention_checks=[check.to_json() for check in checks],
        abandon_after_s=abandon_after_s,
        completion_code=completion_code or secrets.token_hex(4).upper(),
        prolific_completion_url=prolific_completion_url,
    )
    session.add(study)
    session.flush()
    for spec in datasets:
        study_repo.add_dataset(session, study, spec.name, spec.subset_size)
    return study


def set_study_status(session: Session, slug: str, status: str) -> Study:
    if status not in {s.value for s in StudyStatus}:
        raise Unprocessable(f"status is {status!r}; allowed: {[s.value for s in StudyStatus]}")
    study = study_repo.require_study(session, slug)
    study.status = status
    session.flush()
    return study


def add_gaits(
    session: Session,
    slug: str,
    dataset_name: str,
    gaits: Sequence[tuple[str, Gait]],
    *,
    subset_size: int = DEFAULT_SUBSET_SIZE,
) -> ImportReport:
    """Add ``(gait_id, gait)`` pairs as stimuli of dataset ``dataset_name`` of study ``slug``.

    The dataset is created (with ``subset_size``) when missing. Gait ids must be new in the
    study: any duplicate refuses the whole batch, naming the duplicates.
    """
    study = study_repo.get_study(session, slug)
    if study is None:
        raise NotFound(f"no study with slug {slug!r}; create it first")
    if not dataset_name or len(dataset_name) > 100:
        raise Unprocessable(f"dataset name {dataset_name!r} must have 1-100 characters")
    ids = [gait_id for gait_id, _ in gaits]
    repeated = sorted({g for g in ids if ids.count(g) > 1})
    if repeated:
        raise Conflict(f"gait ids repeated within this import: {repeated}")
    existing = study_repo.study_gait_ids(session, study.id) & set(ids)
    if existing:
        raise Conflict(
            f"study {slug!r} already has gaits {sorted(existing)}; nothing was imported"
        )
    dataset = study_repo.get_dataset(session, study.id, dataset_name)
    created = dataset is None
    if dataset is None:
        _check_subset(dataset_name, subset_size)
        dataset = study_repo.add_dataset(session, study, dataset_name, subset_size)
    for gait_id, gait in gaits:
        study_repo.add_stimulus(
            session,
            dataset,
            gait_id=gait_id,
            frames=gait.frames,
            fps=gait.fps,
            source=str(gait.source)[:500],
            meta={str(k): _json_safe(v) for k, v in gait.metadata.items()},
        )
    session.flush()
    counts = study_repo.stimulus_counts(session, study.id)
    n_gaits = sum(1 for dataset_id, _stimulus, _n in counts if dataset_id == dataset.id)
    return ImportReport(
        study=slug,
        dataset=dataset_name,
        dataset_created=created,
        added=ids,
        n_gaits=n_gaits,
        subset_size=int(dataset.subset_size),
    )


def _json_safe(value: object) -> object:
    """Metadata as plain JSON (numbers, strings, lists, dicts); anything else as its str()."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, float):
        return value if math.isfinite(value) else None  # JSON has no NaN (PostgreSQL refuses it)
    if value is None or isinstance(value, bool | int | str):
        return value
    if hasattr(value, "tolist"):
        return _json_safe(value.tolist())
    return str(value)
