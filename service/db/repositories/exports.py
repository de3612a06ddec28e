"""Rows for the CSV exports, streamed from the database (``yield_per``), never all in memory.

``iter_response_rows`` is the long form of INTERFACES.md (one row per item of each answer)
with the extra columns of ``RESPONSE_COLUMNS``; ``demeanor export responses``, the web export
and ``demeanor analyze --study`` all read it.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from sqlalchemy import and_, case, func, select
from sqlalchemy.orm import Session

from service.db.models.study import Answer, Dataset, Participant, Stimulus, Study, Trial
from service.db.repositories.study import require_study

__all__ = [
    "PARTICIPANT_COLUMNS",
    "RESPONSE_COLUMNS",
    "iter_participant_rows",
    "iter_response_rows",
]

RESPONSE_COLUMNS: tuple[str, ...] = (
    "participant_id",
    "gait_id",
    "dataset",
    "item",
    "rating",
    "trial_id",
    "trial_position",
    "is_attention_check",
    "attention_passed",
    "watched_ms",
    "answered_at",
    "platform",
    "worker_id",
)

PARTICIPANT_COLUMNS: tuple[str, ...] = (
    "participant_id",
    "platform",
    "worker_id",
    "assignment_id",
    "hit_id",
    "prolific_study_id",
    "prolific_session_id",
    "dataset",
    "status",
    "started_at",
    "last_active_at",
    "completed_at",
    "abandoned_at",
    "n_trials",
    "n_answered",
    "attention_checks",
    "attention_checks_passed",
    "total_watched_ms",
    "gender",
    "age",
)

_BATCH = 500


def iter_response_rows(session: Session, study_slug: str) -> Iterator[dict[str, Any]]:
    """One dict per (answer, item), in participant, trial position and item order.

    Keys are ``RESPONSE_COLUMNS`` in that order; ``answered_at`` is the server's receipt time
    (ISO 8601 UTC), ``attention_passed`` is None for rating trials.
    """
    study = require_study(session, study_slug)
    item_names = [str(item["name"]) for item in study.items]
    statement = (
        select(
            Participant.id,
            Participant.platform,
            Participant.worker_id,
            Stimulus.gait_id,
            Dataset.name,
            Trial.id,
            Trial.position,
            Trial.kind,
            Answer.ratings,
            Answer.attention_passed,
            Answer.watched_ms,
            Answer.received_at,
        )
        .join(Trial, Trial.id == Answer.trial_id)
        .join(Participant, Participant.id == Answer.participant_id)
        .join(Stimulus, Stimulus.id == Trial.stimulus_id)
        .join(Dataset, Dataset.id == Stimulus.dataset_id)
        .where(Participant.study_id == study.id)
        .order_by(Participant.id, Trial.position)
        .execution_options(yield_per=_BATCH)
    )
    for (
        participant_id,
        platform,
        worker_id,
        gait_id,
        dataset,
        trial_id,
        position,
        kind,
        ratings,
        passed,
        watched_ms,
        received_at,
    ) in session.execute(statement):
        for item in item_names:
            if item not in ratings:
                continue
            yield {
                "participant_id": str(participant_id),
                "gait_id": gait_id,
                "dataset": dataset,
                "item": item,
                "rating": int(ratings[item]),
                "trial_id": int(trial_id),
                "trial_position": int(position),
                "is_attention_check": kind == "attention_check",
                "attention_passed": passed,
                "watched_ms": int(watched_ms),
                "answered_at": received_at.isoformat(),
                "platform": platform,
                "worker_id": worker_id,
            }


def iter_participant_rows(session: Session, study_slug: str) -> Iterator[dict[str, Any]]:
    """One dict per participant of the study (``PARTICIPANT_COLUMNS``), in sign-up order."""
    study: Study = require_study(session, study_slug)
    n_trials = (
        select(func.count(Trial.id))
        .where(Trial.participant_id == Participant.id)
        .correlate(Participant)
        .scalar_subquery()
    )
    answers = (
        select(
            Answer.participant_id.label("pid"),
            func.count(Answer.id).label("n_answered"),
            func.sum(case((Answer.attention_passed.is_not(None), 1), else_=0)).label("checks"),
            func.sum(case((Answer.attention_passed.is_(True), 1), else_=0)).label("passed"),
            func.sum(Answer.watched_ms).label("watched"),
        )
        .group_by(Answer.participant_id)
        .subquery()
    )
    statement = (
        select(Participant, Dataset.name, n_trials, answers)
        .join(Dataset, Dataset.id == Participant.dataset_id)
        .outerjoin(answers, and_(answers.c.pid == Participant.id))
        .where(Participant.study_id == study.id)
        .order_by(Participant.id)
        .execution_options(yield_per=_BATCH)
    )
    for row in session.execute(statement):
        p: Participant = row[0]
        demographics = p.demographics or {}
        yield {
            "participant_id": str(p.id),
            "platform": p.platform,
            "worker_id": p.worker_id,
            "assignment_id": p.assignment_id,
            "hit_id": p.hit_id,
            "prolific_study_id": p.prolific_study_id,
            "prolific_session_id": p.prolific_session_id,
            "dataset": row[1],
            "status": p.status,
            "started_at": p.started_at.isoformat(),
            "last_active_at": p.last_active_at.isoformat(),
            "completed_at": p.completed_at.isoformat() if p.completed_at else None,
            "abandoned_at": p.abandoned_at.isoformat() if p.abandoned_at else None,
            "n_trials": int(row[2] or 0),
            "n_answered": int(row.n_answered or 0),
            "attention_checks": int(row.checks or 0),
            "attention_checks_passed": int(row.passed or 0),
            "total_watched_ms": int(row.watched or 0),
            "gender": demographics.get("gender"),
            "age": demographics.get("age"),
        }
