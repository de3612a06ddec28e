"""Hand-written SQL for the participant lane's common cases (``service.web.participant_lane``).

The ORM repositories are the reference; these few statements do the same work for the requests
a study sends thousands of times (an answer, a stimulus download) at a fraction of the CPU: one
joined lookup, one update and one insert per answer, run on the DBAPI cursor of a connection
whose transaction SQLAlchemy began (so the SQLite write lock and its hooks still apply). Values
go through the columns' own type processors, so the rows are exactly what the ORM writes and
reads (tested side by side in tests/test_participant_lane.py).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import orjson
from sqlalchemy.engine import Connection

from service.db.base import UtcDateTime

__all__ = ["AnswerContext", "answer_context", "stimulus_cache_key", "store_new_answer"]

_ANSWER_CONTEXT = """
SELECT p.id, p.status, s.status, s.items, t.id, t.kind, t.attention_expected, a.id,
       (SELECT count(*) FROM trial WHERE trial.participant_id = p.id),
       (SELECT count(*) FROM answer WHERE answer.participant_id = p.id)
FROM session_token k
JOIN participant p ON p.id = k.participant_id
JOIN study s ON s.id = p.study_id
LEFT JOIN trial t ON t.id = :trial_id AND t.participant_id = p.id
LEFT JOIN answer a ON a.trial_id = t.id
WHERE k.token_hash = :token_hash
"""
# The reference path's order (service.studies.sessions.submit_answer): the participant's
# activity first, then the answer; the same lock order on PostgreSQL.
_TOUCH_PARTICIPANT = "UPDATE participant SET last_active_at = :now WHERE id = :participant_id"
_INSERT_ANSWER = """
INSERT INTO answer (trial_id, participant_id, ratings, watched_ms, dropped_frames,
                    client_shown_at, client_answered_at, attention_passed, received_at)
VALUES (:trial_id, :participant_id, {ratings}, :watched_ms, :dropped_frames,
        :client_shown_at, :client_answered_at, :attention_passed, :received_at)
ON CONFLICT (trial_id) DO NOTHING
RETURNING id
"""
_STIMULUS_KEY = """
SELECT s.status, s.slug, s.created_at, m.gait_id
FROM stimulus m JOIN study s ON s.id = m.study_id
WHERE m.id = :stimulus_id
"""
_NAMED = re.compile(r"(?<![:\w]):(\w+)")
_statements: dict[tuple[str, str], str] = {}


def _sql(connection: Connection, text: str) -> str:
    """``text`` in the driver's parameter style: sqlite3 takes ``:name``, psycopg ``%(name)s``."""
    dialect = connection.dialect.name
    found = _statements.get((dialect, text))
    if found is None:
        found = text.format(ratings="CAST(:ratings AS JSON)" if dialect == "postgresql"
                            else ":ratings")
        if dialect != "sqlite":
            found = _NAMED.sub(r"%(\1)s", found)
        _statements[(dialect, text)] = found
    return found


def _execute(connection: Connection, text: str, params: dict[str, Any]) -> Any:
    cursor = connection.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
    cursor.execute(_sql(connection, text), params)
    return cursor


def _json(connection: Connection, value: Any) -> Any:
    # SQLite keeps JSON as text; psycopg hands back parsed values.
    if value is None or connection.dialect.name != "sqlite":
        return value
    return orjson.loads(value)


_datetime = UtcDateTime()
_datetime_processors: dict[str, tuple[Any, Any]] = {}


def _datetime_processor(connection: Connection, index: int) -> Any:
    # The dialect's own DateTime conversion (SQLite keeps text) wrapped by UtcDateTime's,
    # exactly as the ORM applies them; built once per dialect.
    dialect = connection.dialect
    found = _datetime_processors.get(dialect.name)
    if found is None:
        impl = _datetime.dialect_impl(dialect)
        found = (impl.bind_processor(dialect), impl.result_processor(dialect, None))
        _datetime_processors[dialect.name] = found
    return found[index]


def _bind_datetime(connection: Connection, value: datetime | None) -> Any:
    process = _datetime_processor(connection, 0)
    return value if process is None or value is None else process(value)


def _result_datetime(connection: Connection, value: Any) -> datetime | None:
    process = _datetime_processor(connection, 1)
    return value if process is None else process(value)


@dataclass(frozen=True)
class AnswerContext:
    """What an answer needs to know, read in one query (``trial_id`` None: not this session's)."""

    participant_id: int
    participant_status: str
    study_status: str
    items: list[dict[str, Any]]
    trial_id: int | None
    trial_kind: str | None
    attention_expected: dict[str, Any] | None
    answered_already: bool
    answered: int
    total: int


def answer_context(
    connection: Connection, token_hash: str, trial_id: int
) -> AnswerContext | None:
    """The token's participant, study and trial ``trial_id`` with its progress; None if unknown."""
    row = _execute(
        connection, _ANSWER_CONTEXT, {"token_hash": token_hash, "trial_id": trial_id}
    ).fetchone()
    if row is None:
        return None
    return AnswerContext(
        participant_id=int(row[0]),
        participant_status=str(row[1]),
        study_status=str(row[2]),
        items=_json(connection, row[3]),
        trial_id=None if row[4] is None else int(row[4]),
        trial_kind=row[5],
        attention_expected=_json(connection, row[6]),
        answered_already=row[7] is not None,
        answered=int(row[9]),
        total=int(row[8]),
    )


def store_new_answer(connection: Connection, values: dict[str, Any]) -> bool:
    """Mark the participant active and insert the answer; False if the trial has one already.

    ``values`` are the answer's columns as ``service.studies.sessions`` builds them (ratings as
    a dict, datetimes aware). The caller's transaction is rolled back on False.
    """
    now = _bind_datetime(connection, values["received_at"])
    _execute(connection, _TOUCH_PARTICIPANT,
             {"now": now, "participant_id": values["participant_id"]})
    params = {
        **values,
        # json.dumps is what SQLAlchemy's JSON type writes on both databases: the same text.
        "ratings": json.dumps(values["ratings"]),
        "client_shown_at": _bind_datetime(connection, values["client_shown_at"]),
        "client_answered_at": _bind_datetime(connection, values["client_answered_at"]),
        "received_at": now,
    }
    return _execute(connection, _INSERT_ANSWER, params).fetchone() is not None


def stimulus_cache_key(
    connection: Connection, stimulus_id: int
) -> tuple[str, str, str, str] | None:
    """``(study status, slug, str(study created_at), gait id)`` of a stimulus, None if unknown.

    The same values ``service.studies.stimuli.stimulus_body`` keys its cache with.
    """
    row = _execute(connection, _STIMULUS_KEY, {"stimulus_id": stimulus_id}).fetchone()
    if row is None:
        return None
    return str(row[0]), str(row[1]), str(_result_datetime(connection, row[2])), str(row[3])
