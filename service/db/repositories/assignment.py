"""Allocation under a per-study lock, and the release of abandoned sessions.

Serialisation: every allocation (and every release) for a study runs while holding that study's
lock, so no two participants are allocated from a stale count:

* PostgreSQL: ``SELECT ... FROM study WHERE slug = ... FOR UPDATE`` (see
  :func:`service.db.repositories.study.require_study`); concurrent sign-ups from any number of
  processes queue on the row, and each reads the counters after the previous one committed
  (READ COMMITTED takes a fresh snapshot per statement).
* SQLite: the unit of work begins with ``BEGIN IMMEDIATE`` (``service.db.engine.begin_write``),
  the database-wide write lock, which also serialises across processes.

Counters: ``stimulus_allocation.n_allocated`` is changed only with relative
``UPDATE ... SET n = n + d`` statements here, so reading the state of a study costs one query
over its gaits.
"""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Iterable, Sequence
from datetime import datetime, timedelta

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.core.study.assignment import DatasetState
from service.db.models.study import (
    Dataset,
    Participant,
    ParticipantStatus,
    StimulusAllocation,
    Study,
    Trial,
    TrialKind,
)
from service.db.repositories.study import stimulus_counts

__all__ = [
    "adjust_counts",
    "dataset_rows",
    "dataset_states",
    "dataset_states_from",
    "rated_stimulus_ids",
    "release_abandoned",
    "seeded_rng",
]


def dataset_rows(session: Session, study_id: int) -> list[tuple[int, str, int]]:
    """``(id, name, subset_size)`` of each dataset of the study, in id order."""
    rows = session.execute(
        select(Dataset.id, Dataset.name, Dataset.subset_size)
        .where(Dataset.study_id == study_id)
        .order_by(Dataset.id)
    )
    return [(int(d), str(name), int(k)) for d, name, k in rows]


def dataset_states(
    session: Session, study_id: int, datasets: Sequence[tuple[int, str, int]] | None = None
) -> list[DatasetState]:
    """The assignment policy's view of a study: each dataset's subset size and gait counts.

    ``datasets`` are the study's ``dataset_rows`` when the caller has read them already.
    """
    if datasets is None:
        datasets = dataset_rows(session, study_id)
    return dataset_states_from(datasets, stimulus_counts(session, study_id))


def dataset_states_from(
    datasets: Sequence[tuple[int, str, int]], counts: Iterable[tuple[int, int, int]]
) -> list[DatasetState]:
    """``DatasetState`` of each dataset from its rows and ``(dataset, stimulus, n)`` counts."""
    by_dataset: dict[int, dict[int, int]] = {d: {} for d, _, _ in datasets}
    for dataset_id, stimulus_id, n in counts:
        by_dataset[dataset_id][stimulus_id] = n
    return [DatasetState(d, k, by_dataset[d]) for d, _, k in datasets]


def adjust_counts(session: Session, stimulus_ids: Iterable[int], delta: int) -> None:
    """Add ``delta`` to ``n_allocated`` of each stimulus (once per occurrence in the list)."""
    by_times = Counter(stimulus_ids)
    groups: dict[int, list[int]] = {}
    for stimulus_id, times in by_times.items():
        groups.setdefault(times, []).append(stimulus_id)
    for times, ids in groups.items():
        session.execute(
            update(StimulusAllocation)
            .where(StimulusAllocation.stimulus_id.in_(sorted(ids)))
            .values(n_allocated=StimulusAllocation.n_allocated + delta * times)
            .execution_options(synchronize_session=False)
        )


def rated_stimulus_ids(session: Session, participant_ids: Sequence[int]) -> list[int]:
    """The gaits held by these participants' rating trials (what their allocation counted)."""
    if not participant_ids:
        return []
    return [
        int(s)
        for s in session.scalars(
            select(Trial.stimulus_id).where(
                Trial.participant_id.in_(participant_ids),
                Trial.kind == TrialKind.RATING.value,
            )
        )
    ]


def release_abandoned(session: Session, study: Study, now: datetime) -> int:
    """Release every stale in-progress session of ``study``; the caller holds the study's lock.

    One conditional ``UPDATE ... RETURNING`` marks them: the staleness test is part of the
    statement, so a session whose answer commits meanwhile is re-checked by the database
    (PostgreSQL re-evaluates the condition on the new row version) and stays in progress.
    Returns how many sessions were released.
    """
    cutoff = now - timedelta(seconds=study.abandon_after_s)
    released = [
        int(p)
        for p in session.scalars(
            update(Participant)
            .where(
                Participant.study_id == study.id,
                Participant.status == ParticipantStatus.IN_PROGRESS.value,
                Participant.last_active_at < cutoff,
            )
            .values(status=ParticipantStatus.ABANDONED.value, abandoned_at=now)
            .returning(Participant.id)
            .execution_options(synchronize_session="fetch")
        )
    ]
    adjust_counts(session, rated_stimulus_ids(session, released), -1)
    return len(released)


def seeded_rng(seed: int | None) -> random.Random:
    """The tie-breaking generator: seeded for tests and reproducible runs, else from the OS."""
    if seed is None:
        return random.Random(random.SystemRandom().getrandbits(64))
    return random.Random(seed)
