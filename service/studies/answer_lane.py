"""The common case of storing an answer, on a bare connection: the participant lane's use case.

``service.studies.sessions.submit_answer`` is the reference and answers every case. This module
answers only the case that a study sends thousands of times: a known token, a trial of that
session not yet answered, a participant in progress in an open or paused study, valid ratings.
For anything else it returns None and stores nothing, and the caller hands the request to the
reference path, so every error (and every rare path: a duplicate, a reactivation, a conflict)
keeps one implementation and one message.
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy.engine import Connection

from service.core.study.design import items_from_json, validate_ratings
from service.db.models.study import ParticipantStatus, StudyStatus
from service.db.repositories import lane as lane_repo
from service.studies.sessions import TOKEN_LENGTHS, AnswerIn, AnswerOutcome, answer_values
from service.studies.tokens import hash_token

__all__ = ["try_store_new_answer"]

_LIVE_STUDY = frozenset({StudyStatus.OPEN.value, StudyStatus.PAUSED.value})
_IN_PROGRESS = ParticipantStatus.IN_PROGRESS.value


def try_store_new_answer(
    connection: Connection, token: str, trial_id: int, answer_in: AnswerIn, now: datetime
) -> AnswerOutcome | None:
    """Store a first answer to ``trial_id`` and return its outcome, or None (nothing stored).

    ``connection`` is in a writing transaction the caller commits when an outcome comes back
    and rolls back otherwise.
    """
    if len(token) not in TOKEN_LENGTHS or answer_in.watched_ms < 0:
        return None
    context = lane_repo.answer_context(connection, hash_token(token), trial_id)
    if (
        context is None
        or context.trial_id is None
        or context.trial_kind is None
        or context.answered_already
        or context.participant_status != _IN_PROGRESS
        or context.study_status not in _LIVE_STUDY
    ):
        return None
    try:
        ratings = validate_ratings(items_from_json(context.items), answer_in.ratings)
    except ValueError:
        return None
    values = answer_values(
        context.trial_id, context.trial_kind, context.attention_expected,
        context.participant_id, ratings, answer_in, now,
    )
    if not lane_repo.store_new_answer(connection, values):
        return None  # a concurrent first answer won: the reference path tells which
    return AnswerOutcome(
        created=True,
        trial_id=context.trial_id,
        received_at=now,
        # Counted before this insert, in the same transaction.
        answered=context.answered + 1,
        total=context.total,
    )
