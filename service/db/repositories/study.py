"""Studies, datasets and stimuli: lookups and inserts."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.db.models.study import Dataset, Stimulus, StimulusAllocation, Study
from service.errors import NotFound

__all__ = [
    "add_dataset",
    "add_stimulus",
    "count_studies",
    "frames_from_bytes",
    "frames_to_bytes",
    "get_dataset",
    "get_stimulus",
    "get_study",
    "list_datasets",
    "require_study",
    "stimulus_counts",
    "study_gait_ids",
]


def frames_to_bytes(frames: NDArray[np.float64]) -> bytes:
    """The joint array as .npy bytes (``numpy.save``, no pickle)."""
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(frames, dtype=np.float64), allow_pickle=False)
    return buffer.getvalue()


def frames_from_bytes(data: bytes) -> NDArray[np.float64]:
    array = np.load(io.BytesIO(data), allow_pickle=False)
    return np.asarray(array, dtype=np.float64)


def get_study(session: Session, slug: str, *, for_update: bool = False) -> Study | None:
    """The study with ``slug``; ``for_update`` locks its row (PostgreSQL ``FOR UPDATE``)."""
    statement = select(Study).where(Study.slug == slug)
    if for_update:
        statement = statement.with_for_update()
    return session.scalars(statement).one_or_none()


def require_study(session: Session, slug: str, *, for_update: bool = False) -> Study:
    study = get_study(session, slug, for_update=for_update)
    if study is None:
        raise NotFound(f"no study with slug {slug!r}")
    return study


def count_studies(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(Study)) or 0)


def list_datasets(session: Session, study_id: int) -> list[Dataset]:
    return list(
        session.scalars(select(Dataset).where(Dataset.study_id == study_id).order_by(Dataset.id))
    )


def get_dataset(session: Session, study_id: int, name: str) -> Dataset | None:
    return session.scalars(
        select(Dataset).where(Dataset.study_id == study_id, Dataset.name == name)
    ).one_or_none()


def add_dataset(session: Session, study: Study, name: str, subset_size: int) -> Dataset:
    dataset = Dataset(study_id=study.id, name=name, subset_size=subset_size)
    session.add(dataset)
    session.flush()
    return dataset


def study_gait_ids(session: Session, study_id: int) -> set[str]:
    return set(session.scalars(select(Stimulus.gait_id).where(Stimulus.study_id == study_id)))


def add_stimulus(
    session: Session,
    dataset: Dataset,
    *,
    gait_id: str,
    frames: NDArray[np.float64],
    fps: float,
    source: str = "",
    meta: dict[str, Any] | None = None,
) -> Stimulus:
    stimulus = Stimulus(
        study_id=dataset.study_id,
        dataset_id=dataset.id,
        gait_id=gait_id,
        fps=float(fps),
        n_frames=int(frames.shape[0]),
        frames=frames_to_bytes(frames),
        source=source,
        meta=meta or {},
    )
    session.add(stimulus)
    session.flush()
    session.add(StimulusAllocation(
        stimulus_id=stimulus.id, study_id=stimulus.study_id, dataset_id=stimulus.dataset_id,
        n_allocated=0,
    ))
    session.flush()
    return stimulus


def get_stimulus(session: Session, stimulus_id: int) -> tuple[Stimulus, Study]:
    row = session.execute(
        select(Stimulus, Study).join(Study, Study.id == Stimulus.study_id).where(
            Stimulus.id == stimulus_id
        )
    ).one_or_none()
    if row is None:
        raise NotFound(f"no stimulus with id {stimulus_id}")
    return row[0], row[1]


def stimulus_counts(session: Session, study_id: int) -> Sequence[tuple[int, int, int]]:
    """``(dataset_id, stimulus_id, n_allocated)`` for every gait of the study: O(gaits)."""
    counter = StimulusAllocation
    rows = session.execute(
        select(counter.dataset_id, counter.stimulus_id, counter.n_allocated)
        .where(counter.study_id == study_id)
        .order_by(counter.stimulus_id)
    )
    return [(int(d), int(s), int(n)) for d, s, n in rows]
