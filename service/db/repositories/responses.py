"""Participants, their trials and their answers."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import groupby
from typing import Any

from sqlalchemy import and_, bindparam, delete, func, insert, select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.db.models.study import Answer, Participant, SessionToken, Study, Trial

__all__ = [
    "add_token",
    "add_trials",
    "answer_context",
    "find_participant",
    "find_participant_and_study_by_token_hash",
    "find_participant_by_token_hash",
    "get_trial",
    "insert_answer",
    "insert_answer_once",
    "participant_trials",
    "progress",
    "revoke_older_tokens",
]


def find_participant(
    session: Session, study_id: int, platform: str, worker_id: str
) -> Participant | None:
    return session.scalars(
        select(Participant).where(
            Participant.study_id == study_id,
            Participant.platform == platform,
            Participant.worker_id == worker_id,
        )
    ).one_or_none()


def find_participant_by_token_hash(session: Session, token_hash: str) -> Participant | None:
    return session.scalars(
        select(Participant)
        .join(SessionToken, SessionToken.participant_id == Participant.id)
        .where(SessionToken.token_hash == token_hash)
    ).one_or_none()


def find_participant_and_study_by_token_hash(
    session: Session, token_hash: str
) -> tuple[Participant, Study] | None:
    """The token's participant and study in one query (the hot path of every token request)."""
    row = session.execute(
        select(Participant, Study)
        .join(SessionToken, SessionToken.participant_id == Participant.id)
        .join(Study, Study.id == Participant.study_id)
        .where(SessionToken.token_hash == token_hash)
    ).one_or_none()
    return None if row is None else (row[0], row[1])


# The answer path's statements are built once, with bound parameters: building and cache-keying
# a statement per request cost as much as running it (measured on SQLite: 2.9 -> 1.8 ms per answer).
_ANSWER_CONTEXT = (
    select(Participant, Study, Trial, Answer)
    .join(SessionToken, SessionToken.participant_id == Participant.id)
    .join(Study, Study.id == Participant.study_id)
    .outerjoin(
        Trial,
        and_(Trial.id == bindparam("trial_id"), Trial.participant_id == Participant.id),
    )
    .outerjoin(Answer, Answer.trial_id == Trial.id)
    .where(SessionToken.token_hash == bindparam("token_hash"))
)
_PROGRESS = (
    select(func.count(Answer.id), func.count(Trial.id))
    .select_from(Trial)
    .outerjoin(Answer, Answer.trial_id == Trial.id)
    .where(Trial.participant_id == bindparam("participant_id"))
)
_answer_table = Answer.__table__
_INSERT_ONCE = {
    name: dialect.insert(_answer_table)
    .on_conflict_do_nothing(index_elements=[_answer_table.c.trial_id])
    .returning(_answer_table.c.id)
    for name, dialect in (("sqlite", sqlite), ("postgresql", postgresql))
}


def answer_context(
    session: Session, token_hash: str, trial_id: int
) -> tuple[Participant, Study, Trial | None, Answer | None] | None:
    """Everything an answer needs, in one query: the token's participant and study, and the
    trial ``trial_id`` if it is that participant's (else None) with its stored answer (or None).

    None when the token is unknown.
    """
    row = session.execute(
        _ANSWER_CONTEXT, {"token_hash": token_hash, "trial_id": trial_id}
    ).one_or_none()
    return None if row is None else (row[0], row[1], row[2], row[3])


def add_token(session: Session, participant: Participant, token_hash: str) -> None:
    session.add(SessionToken(participant_id=participant.id, token_hash=token_hash))
    session.flush()


def revoke_older_tokens(session: Session, participant_id: int, *, keep: int) -> int:
    """Delete the participant's tokens but the ``keep`` newest; returns how many went."""
    newest = (
        select(SessionToken.id)
        .where(SessionToken.participant_id == participant_id)
        .order_by(SessionToken.id.desc())
        .limit(keep)
    )
    # Materialised first: MySQL-style "IN (subquery with LIMIT)" is not portable, and the list
    # is at most ``keep`` ids.
    kept = list(session.scalars(newest))
    result = session.execute(
        delete(SessionToken)
        .where(SessionToken.participant_id == participant_id, SessionToken.id.not_in(kept))
        .execution_options(synchronize_session=False)
    )
    session.flush()
    return int(getattr(result, "rowcount", 0) or 0)


def add_trials(
    session: Session, participant: Participant, trials: Sequence[dict[str, Any]]
) -> list[Trial]:
    """Insert the participant's trials in order and return them, read back with their ids.

    Each run of trials with the same columns is one executemany INSERT, in position order (so
    ids still grow with position), then one SELECT: the unit of work's per-object INSERT ...
    RETURNING (SQLite cannot batch it in order) cost a statement per trial. Columns a trial
    does not set are left out rather than sent as None, which JSON columns would store as a
    JSON null instead of SQL NULL.
    """
    rows = [{"participant_id": participant.id, "position": i, **t} for i, t in enumerate(trials)]
    for _, run in groupby(rows, key=lambda row: sorted(row)):
        session.execute(insert(Trial), list(run))
    return list(
        session.scalars(
            select(Trial).where(Trial.participant_id == participant.id).order_by(Trial.position)
        )
    )


def participant_trials(
    session: Session, participant_id: int
) -> list[tuple[Trial, Answer | None]]:
    """The participant's trials in order, each with its answer (or None)."""
    rows = session.execute(
        select(Trial, Answer)
        .outerjoin(Answer, Answer.trial_id == Trial.id)
        .where(Trial.participant_id == participant_id)
        .order_by(Trial.position)
    ).all()
    return [(trial, answer) for trial, answer in rows]


def get_trial(
    session: Session, participant_id: int, trial_id: int
) -> tuple[Trial, Answer | None] | None:
    row = session.execute(
        select(Trial, Answer)
        .outerjoin(Answer, Answer.trial_id == Trial.id)
        .where(Trial.id == trial_id, Trial.participant_id == participant_id)
    ).one_or_none()
    return None if row is None else (row[0], row[1])


def progress(session: Session, participant_id: int) -> tuple[int, int]:
    """``(answered, total)`` trials of the participant, counted in one query."""
    answered, total = session.execute(_PROGRESS, {"participant_id": participant_id}).one()
    return int(answered), int(total)


def insert_answer_once(session: Session, values: dict[str, Any]) -> bool:
    """Insert one answer row; False when its trial already has one (nothing is changed then).

    One ``INSERT ... ON CONFLICT (trial_id) DO NOTHING`` on SQLite and PostgreSQL (no
    savepoint round trips): a concurrent duplicate waits for the first writer's commit
    (PostgreSQL) or for the write lock (SQLite) and then inserts nothing. Other dialects use
    the savepoint of :func:`insert_answer`. ``values`` are the answer's column values.
    """
    statement = _INSERT_ONCE.get(session.get_bind().dialect.name)
    if statement is None:
        return insert_answer(session, Answer(**values)) is not None
    # A Core statement on the session's connection: no ORM bulk-insert machinery per call.
    result = session.connection().execute(statement, values)
    return result.scalar_one_or_none() is not None


def insert_answer(session: Session, answer: Answer) -> Answer | None:
    """Insert ``answer``; None when the trial already has one (a concurrent duplicate).

    The insert runs in a savepoint so a unique-constraint race leaves the unit of work usable.
    """
    try:
        with session.begin_nested():
            session.add(answer)
            session.flush()
    except IntegrityError:
        return None
    return answer
