"""Analysis runs, the labels they gave each stimulus, and the per-stimulus feature cache."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.db.models.ml import AnalysisRun, GaitLabel, StimulusFeature
from service.db.models.study import Dataset, Stimulus, Study
from service.errors import NotFound

__all__ = [
    "LABEL_COLUMNS",
    "LabelledStimulus",
    "StimulusRow",
    "add_analysis_run",
    "add_gait_labels",
    "cached_features",
    "get_analysis_run",
    "label_level_counts",
    "labelled_stimuli",
    "latest_analysis_run",
    "store_features",
    "study_by_slug",
    "study_stimuli",
]

# The labels CSV of INTERFACES.md, in order.
LABEL_COLUMNS = (
    "gait_id",
    "dataset",
    "n_raters",
    "mean_submissive",
    "mean_withdrawn",
    "mean_dominant",
    "mean_confident",
    "score",
    "r",
    "level5",
    "level3",
)


@dataclass(frozen=True)
class StimulusRow:
    """A stimulus with its dataset name (frames still as .npy bytes)."""

    id: int
    gait_id: str
    dataset: str
    fps: float
    n_frames: int
    frames: bytes
    meta: dict[str, Any]


@dataclass(frozen=True)
class LabelledStimulus:
    stimulus: StimulusRow
    label: GaitLabel

    def label_row(self) -> dict[str, Any]:
        """The labels CSV row (``LABEL_COLUMNS``)."""
        label = self.label
        return {
            "gait_id": self.stimulus.gait_id,
            "dataset": self.stimulus.dataset,
            "n_raters": label.n_raters,
            "mean_submissive": label.mean_submissive,
            "mean_withdrawn": label.mean_withdrawn,
            "mean_dominant": label.mean_dominant,
            "mean_confident": label.mean_confident,
            "score": label.score,
            "r": label.r,
            "level5": label.level5,
            "level3": label.level3,
        }


def study_by_slug(session: Session, slug: str) -> Study:
    study = session.scalars(select(Study).where(Study.slug == slug)).first()
    if study is None:
        known = list(session.scalars(select(Study.slug).order_by(Study.slug).limit(20)))
        raise NotFound(f"study {slug!r} does not exist; known studies: {known}")
    return study


def _stimulus_rows(rows: Iterable[Any]) -> list[StimulusRow]:
    return [
        StimulusRow(
            id=s.id,
            gait_id=s.gait_id,
            dataset=dataset,
            fps=s.fps,
            n_frames=s.n_frames,
            frames=s.frames,
            meta=dict(s.meta or {}),
        )
        for s, dataset in rows
    ]


def study_stimuli(session: Session, study_id: int) -> list[StimulusRow]:
    """Every stimulus of a study with its dataset name, in insertion order."""
    rows = session.execute(
        select(Stimulus, Dataset.name)
        .join(Dataset, Dataset.id == Stimulus.dataset_id)
        .where(Stimulus.study_id == study_id)
        .order_by(Stimulus.id)
    )
    return _stimulus_rows(rows)


def add_analysis_run(
    session: Session,
    *,
    study_id: int,
    job_id: int | None,
    params: dict[str, Any],
    result: dict[str, Any],
) -> AnalysisRun:
    run = AnalysisRun(
        study_id=study_id,
        job_id=job_id,
        params=params,
        result=result,
        n_gaits=int(result["n_gaits"]),
        n_participants=int(result["n_participants"]),
        n_ratings=int(result["n_ratings"]),
    )
    session.add(run)
    session.flush()
    return run


def get_analysis_run(session: Session, run_id: int) -> AnalysisRun:
    run = session.get(AnalysisRun, run_id)
    if run is None:
        raise NotFound(f"analysis run {run_id} does not exist")
    return run


def latest_analysis_run(session: Session, study_id: int) -> AnalysisRun | None:
    return session.scalars(
        select(AnalysisRun)
        .where(AnalysisRun.study_id == study_id)
        .order_by(AnalysisRun.id.desc())
        .limit(1)
    ).first()


def add_gait_labels(
    session: Session, run_id: int, labels: Sequence[tuple[int, dict[str, Any]]]
) -> None:
    """Store ``(stimulus_id, analyze gait object)`` pairs as the run's labels."""
    session.add_all(
        GaitLabel(
            analysis_run_id=run_id,
            stimulus_id=stimulus_id,
            n_raters=int(gait["n_raters"]),
            mean_submissive=float(gait["means"]["submissive"]),
            mean_withdrawn=float(gait["means"]["withdrawn"]),
            mean_dominant=float(gait["means"]["dominant"]),
            mean_confident=float(gait["means"]["confident"]),
            score=float(gait["score"]),
            r=float(gait["r"]),
            level5=str(gait["level5"]),
            level3=str(gait["level3"]),
        )
        for stimulus_id, gait in labels
    )
    session.flush()


def labelled_stimuli(
    session: Session, run_id: int, *, level5: str | None = None
) -> list[LabelledStimulus]:
    """The run's labels joined with their stimuli, by gait id; optionally one level only."""
    query = (
        select(GaitLabel, Stimulus, Dataset.name)
        .join(Stimulus, Stimulus.id == GaitLabel.stimulus_id)
        .join(Dataset, Dataset.id == Stimulus.dataset_id)
        .where(GaitLabel.analysis_run_id == run_id)
        .order_by(Stimulus.gait_id)
    )
    if level5 is not None:
        query = query.where(GaitLabel.level5 == level5)
    out = []
    for label, stimulus, dataset in session.execute(query):
        (row,) = _stimulus_rows([(stimulus, dataset)])
        out.append(LabelledStimulus(stimulus=row, label=label))
    return out


def cached_features(
    session: Session, stimulus_ids: Sequence[int], feature_version: str
) -> dict[int, list[float]]:
    """Cached feature vectors of these stimuli for one feature version."""
    if not stimulus_ids:
        return {}
    rows = session.execute(
        select(StimulusFeature.stimulus_id, StimulusFeature.values).where(
            StimulusFeature.feature_version == feature_version,
            StimulusFeature.stimulus_id.in_(list(stimulus_ids)),
        )
    )
    return {stimulus_id: list(values) for stimulus_id, values in rows}


def store_features(
    session: Session, features: dict[int, list[float]], feature_version: str
) -> None:
    """Cache feature vectors (stimulus id -> values); existing entries are left as they are."""
    if not features:
        return
    present = set(cached_features(session, list(features), feature_version))
    session.add_all(
        StimulusFeature(stimulus_id=sid, feature_version=feature_version, values=values)
        for sid, values in features.items()
        if sid not in present
    )
    session.flush()


def label_level_counts(session: Session, run_id: int) -> dict[str, int]:
    """How many gaits of the run carry each five-level label."""
    rows = session.execute(
        select(GaitLabel.level5, func.count(GaitLabel.id))
        .where(GaitLabel.analysis_run_id == run_id)
        .group_by(GaitLabel.level5)
    )
    return {str(level): int(count) for level, count in rows}
