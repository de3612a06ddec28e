"""Characters with a chosen dominance: the paper's Algorithm 1 over the stored labels.

The candidates are the gaits labelled by the analysis run the active model was trained on
(its label source), or by the latest run of a named study.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from service.core.characters import (
    LEVELS5,
    CandidateGait,
    NoQualifyingGaitError,
    choose_character_gait,
)
from service.db.repositories import labels as label_rows
from service.db.repositories import models as model_rows
from service.errors import NotFound
from service.modeling.features import decode_frames

__all__ = ["CharacterChoice", "choose_character"]


@dataclass(frozen=True)
class CharacterChoice:
    gait: CandidateGait
    dataset: str
    level3: str
    r: float
    study: str
    analysis_run_id: int
    model_version_id: int | None

    def to_json(self) -> dict[str, Any]:
        """The answer of ``GET /api/v1/characters`` (``frames`` stays a numpy array)."""
        return {
            "gait_id": self.gait.id,
            "dataset": self.dataset,
            "level": self.gait.level5,
            "level3": self.level3,
            "r": self.r,
            "walking_speed": self.gait.walking_speed,
            "fps": self.gait.fps,
            "n_frames": int(self.gait.frames.shape[0]),
            "frames": self.gait.frames,
            "study": self.study,
            "analysis_run_id": self.analysis_run_id,
            "model_version_id": self.model_version_id,
        }


def _label_source(session: Session, study_slug: str | None) -> tuple[int, int | None]:
    """(analysis run id, model version id or None) whose labels are the candidates."""
    if study_slug is not None:
        study = label_rows.study_by_slug(session, study_slug)
        run = label_rows.latest_analysis_run(session, study.id)
        if run is None:
            raise NotFound(
                f"study {study_slug!r} has no labelled gaits yet; run demeanor train --study "
                f"{study_slug} first"
            )
        return run.id, None
    version = model_rows.active_model_version(session)
    if version is None or version.label_source_run_id is None:
        raise NotFound(
            "no labelled gaits yet: no trained model names its labels (train one with "
            "demeanor train --study SLUG, or pass study=SLUG)"
        )
    return version.label_source_run_id, version.id


def choose_character(
    session: Session,
    *,
    level: str,
    max_speed: float | None = None,
    seed: int | None = None,
    study: str | None = None,
) -> CharacterChoice:
    """Algorithm 1: one labelled gait of ``level`` walking at most ``max_speed`` m/s.

    Raises
    ------
    NotFound
        No labels to choose from, or no gait of that level meets the requirement (the message
        gives the levels present and, for a speed limit, the slowest gait of the level).
    """
    if level not in LEVELS5:
        raise ValueError(f"level is {level!r}; expected one of {list(LEVELS5)}")
    run_id, version_id = _label_source(session, study)
    run = label_rows.get_analysis_run(session, run_id)
    labelled = label_rows.labelled_stimuli(session, run_id, level5=level)
    if not labelled:
        counts = label_rows.label_level_counts(session, run_id)
        present = ", ".join(f"{k}: {counts[k]}" for k in LEVELS5 if k in counts) or "none"
        raise NotFound(
            f"no gait is labelled {level} in analysis run {run_id} "
            f"({sum(counts.values())} labelled gaits; levels present: {present})"
        )
    candidates = [
        CandidateGait(
            id=item.stimulus.gait_id,
            level5=item.label.level5,
            fps=item.stimulus.fps,
            frames=decode_frames(item.stimulus.frames),
        )
        for item in labelled
    ]
    try:
        chosen = choose_character_gait(candidates, level, max_speed=max_speed, seed=seed)
    except NoQualifyingGaitError as exc:
        raise NotFound(str(exc)) from exc
    item = next(i for i in labelled if i.stimulus.gait_id == chosen.id)
    study_slug = study if study is not None else _study_slug(session, run.study_id)
    return CharacterChoice(
        gait=chosen,
        dataset=item.stimulus.dataset,
        level3=item.label.level3,
        r=item.label.r,
        study=study_slug,
        analysis_run_id=run_id,
        model_version_id=version_id,
    )


def _study_slug(session: Session, study_id: int) -> str:
    from service.db.models.study import Study

    study = session.get(Study, study_id)
    return study.slug if study is not None else ""
