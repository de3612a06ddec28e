"""Hand-written SQL for the participant lane's common cases (``service.web.participant_lane``).

The ORM repositories are the reference; these few statements do the same work for the requests
a study sends thousands of times (an answer, a stimulus download) at a fraction of the CPU: one
joined lookup, one update and one insert per answer, run on the DBAPI cursor of a connection
whose transaction SQLAlchemy began (so the SQLite write lock and its hooks still apply). Values
go through the columns' own type processors, so the rows are exactly what the ORM writes and
reads (tested side by side in tests/test_participant_lane.py).

On PostgreSQL the lane's connections are asyncpg's, driven from these plain functions
(``service.db.awaiting``: each statement suspends the unit of work, not the event loop); each
statement is one round trip, so these functions send as few as the rules allow: an answer is
its context (one joined query) and one writing statement, a completion likewise, and neither
needs a transaction of its own (``LaneDatabase.run``'s ``one_write``). A sign-up reads the study,
locks its row, reads the four facts in one statement and writes the participant, its token, its
trials and the counters in another: the lock is held for three round trips (with the commit),
where one statement per table held it for ten, and the study's sign-ups queue on it. On SQLite
every statement runs when executed, on a local file. Both drivers return JSON columns as text,
parsed here.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Generic, TypeVar

import orjson
from sqlalchemy.engine import Connection

from service.db.awaiting import AwaitingConnection
from service.db.base import UtcDateTime

__all__ = [
    "AfterCommit",
    "AnswerContext",
    "CompletionContext",
    "LaneConnection",
    "SignUpFacts",
    "StudyRow",
    "add_participant",
    "answer_context",
    "completion_context",
    "mark_completed",
    "session_stimuli",
    "sign_up_facts",
    "stimulus_cache_key",
    "store_new_answer",
    "study_for_sign_up",
]

T = TypeVar("T")
# What the lane's units of work run on: a SQLite connection of the engine's, or a PostgreSQL
# asyncpg connection used from a greenlet. Both have the engine's ``dialect`` and DBAPI-style
# cursors.
LaneConnection = Connection | AwaitingConnection

_ANSWER_CONTEXT = """
SELECT p.id, p.status, s.status, {items_text}, t.id, t.kind, t.attention_expected, a.id,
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
# PostgreSQL: both in one statement (one round trip, atomic without a transaction of its own),
# the update first still: the insert reads the updated row, so it runs after the update has
# locked it. Only while the session is in progress: a session completed or abandoned since the
# context was read gets no answer here (the reference path then answers).
_TOUCH_AND_INSERT_ANSWER = """
WITH touched AS (
    UPDATE participant SET last_active_at = :received_at
    WHERE id = :participant_id AND status = 'in_progress'
    RETURNING id
)
INSERT INTO answer (trial_id, participant_id, ratings, watched_ms, dropped_frames,
                    client_shown_at, client_answered_at, attention_passed, received_at)
SELECT :trial_id, touched.id, {ratings}, :watched_ms, :dropped_frames,
       :client_shown_at, :client_answered_at, :attention_passed, :received_at
FROM touched
ON CONFLICT (trial_id) DO NOTHING
RETURNING id
"""
_STIMULUS_KEY = """
SELECT s.status, s.slug, s.created_at, m.gait_id
FROM stimulus m JOIN study s ON s.id = m.study_id
WHERE m.id = :stimulus_id
"""
# Sign-up. PostgreSQL serialises allocations on the study's row (as require_study does), locked
# only once the study is known and held for three round trips: the facts read after the lock,
# the one statement of every write, and the commit. SQLite's unit of work already holds the
# database's write lock.
_STUDY = """
SELECT id, slug, title, description, status, consent_text, instructions_text, items,
       attention_checks, abandon_after_s
FROM study WHERE slug = :slug
"""
_LOCK_STUDY = "SELECT status FROM study WHERE id = :study_id FOR UPDATE"
_HAS_WORKER = """
SELECT 1 FROM participant
WHERE study_id = :study_id AND platform = :platform AND worker_id = :worker_id
"""
_HAS_STALE = """
SELECT 1 FROM participant
WHERE study_id = :study_id AND status = 'in_progress' AND last_active_at < :cutoff
LIMIT 1
"""
# PostgreSQL: the four lookups in one statement, run after the lock (so with a snapshot that
# sees every allocation committed before it), datasets and counts as JSON arrays.
_SIGN_UP_FACTS = f"""
SELECT EXISTS ({_HAS_WORKER}),
       EXISTS ({_HAS_STALE}),
       (SELECT CAST(json_agg(json_build_array(id, name, subset_size) ORDER BY id) AS TEXT)
        FROM dataset WHERE study_id = :study_id),
       (SELECT CAST(json_agg(json_build_array(dataset_id, stimulus_id, n_allocated)
                             ORDER BY stimulus_id) AS TEXT)
        FROM stimulus_allocation WHERE study_id = :study_id)
"""
_DATASETS = "SELECT id, name, subset_size FROM dataset WHERE study_id = :study_id ORDER BY id"
_COUNTS = """
SELECT dataset_id, stimulus_id, n_allocated FROM stimulus_allocation
WHERE study_id = :study_id ORDER BY stimulus_id
"""
_INSERT_PARTICIPANT = """
INSERT INTO participant (study_id, dataset_id, platform, worker_id, assignment_id, hit_id,
                         turk_submit_to, prolific_study_id, prolific_session_id, status,
                         user_agent, started_at, last_active_at)
VALUES (:study_id, :dataset_id, :platform, :worker_id, :assignment_id, :hit_id,
        :turk_submit_to, :prolific_study_id, :prolific_session_id, :status,
        :user_agent, :now, :now)
RETURNING id
"""
_INSERT_TOKEN = """
INSERT INTO session_token (participant_id, token_hash, created_at)
VALUES (:participant_id, :token_hash, :now)
"""
_INSERT_RATING_TRIAL = """
INSERT INTO trial (participant_id, position, kind, stimulus_id)
VALUES (:participant_id, :position, :kind, :stimulus_id)
"""
_INSERT_CHECK_TRIAL = """
INSERT INTO trial (participant_id, position, kind, stimulus_id, attention_instruction,
                   attention_expected)
VALUES (:participant_id, :position, :kind, :stimulus_id, :attention_instruction, {expected})
"""
_TRIAL_IDS = "SELECT id FROM trial WHERE participant_id = :participant_id ORDER BY position"
_RAISE_COUNTS = """
UPDATE stimulus_allocation SET n_allocated = n_allocated + :delta WHERE stimulus_id IN ({ids})
"""
# PostgreSQL: a sign-up's every write in one statement (one round trip under the study's lock):
# the participant, its token, its trials (unnested from arrays, in position order) and the
# allocation counters; returns the trial ids in position order.
_ADD_PARTICIPANT = f"""
WITH new_participant AS ({_INSERT_PARTICIPANT}), new_token AS (
    INSERT INTO session_token (participant_id, token_hash, created_at)
    SELECT id, :token_hash, :now FROM new_participant
), new_trials AS (
    INSERT INTO trial (participant_id, position, kind, stimulus_id, attention_instruction,
                       attention_expected)
    SELECT p.id, t.position, t.kind, t.stimulus_id, t.instruction, CAST(t.expected AS JSON)
    FROM new_participant p,
         unnest(CAST(:positions AS INTEGER[]), CAST(:kinds AS TEXT[]),
                CAST(:stimulus_ids AS INTEGER[]), CAST(:instructions AS TEXT[]),
                CAST(:expected AS TEXT[])) AS t(position, kind, stimulus_id, instruction, expected)
    RETURNING id, position
), raised AS (
    UPDATE stimulus_allocation SET n_allocated = n_allocated + r.delta
    FROM unnest(CAST(:raised_ids AS INTEGER[]), CAST(:raised_by AS INTEGER[])) AS r(id, delta)
    WHERE stimulus_allocation.stimulus_id = r.id
)
SELECT id FROM new_trials ORDER BY position
"""
# Completion.
_COMPLETION_CONTEXT = """
SELECT p.id, p.status, p.platform, p.assignment_id, p.turk_submit_to, s.status, s.slug,
       s.completion_code, s.prolific_completion_url,
       (SELECT count(*) FROM trial WHERE trial.participant_id = p.id),
       (SELECT count(*) FROM answer WHERE answer.participant_id = p.id)
FROM session_token k
JOIN participant p ON p.id = k.participant_id
JOIN study s ON s.id = p.study_id
WHERE k.token_hash = :token_hash
"""
_MARK_COMPLETED = """
UPDATE participant SET status = 'completed', completed_at = :now, last_active_at = :now
WHERE id = :participant_id AND status = 'in_progress'
RETURNING id
"""
# The bundle: a session's clips with what their cache keys need.
_SESSION_STIMULI = """
SELECT s.status, s.slug, s.created_at, t.stimulus_id, m.gait_id
FROM session_token k
JOIN participant p ON p.id = k.participant_id
JOIN study s ON s.id = p.study_id
JOIN trial t ON t.participant_id = p.id
JOIN stimulus m ON m.id = t.stimulus_id
WHERE k.token_hash = :token_hash
ORDER BY t.position
"""
_statements: dict[tuple[str, str], str] = {}


def _sql(connection: LaneConnection, text: str) -> str:
    """``text`` for the dialect (its casts and locks), parameters still ``:name``: sqlite3
    takes them so, and ``service.db.awaiting`` numbers them for asyncpg."""
    dialect = connection.dialect.name
    found = _statements.get((dialect, text))
    if found is None:
        postgres = dialect == "postgresql"
        found = text.replace("{ratings}", "CAST(:ratings AS JSON)" if postgres else ":ratings")
        found = found.replace(
            "{expected}", "CAST(:attention_expected AS JSON)" if postgres
            else ":attention_expected"
        )
        # The study's items as their stored text on both databases: the caller parses each
        # distinct text once.
        found = found.replace("{items_text}", "CAST(s.items AS TEXT)" if postgres else "s.items")
        _statements[(dialect, text)] = found
    return found


def _cursor(connection: LaneConnection) -> Any:
    if isinstance(connection, AwaitingConnection):
        return connection.cursor()
    return connection.connection.dbapi_connection.cursor()  # type: ignore[union-attr]


def _execute(connection: LaneConnection, text: str, params: dict[str, Any]) -> Any:
    cursor = _cursor(connection)
    cursor.execute(_sql(connection, text), params)
    return cursor


def _json(value: Any) -> Any:
    # Both SQLite and asyncpg (service.db.awaiting) hand JSON columns back as their text.
    return None if value is None else orjson.loads(value)


_datetime = UtcDateTime()
_datetime_processors: dict[str, tuple[Any, Any]] = {}


def _datetime_processor(connection: LaneConnection, index: int) -> Any:
    # The dialect's own DateTime conversion (SQLite keeps text) wrapped by UtcDateTime's,
    # exactly as the ORM applies them; built once per dialect.
    dialect = connection.dialect
    found = _datetime_processors.get(dialect.name)
    if found is None:
        impl = _datetime.dialect_impl(dialect)
        found = (impl.bind_processor(dialect), impl.result_processor(dialect, None))
        _datetime_processors[dialect.name] = found
    return found[index]


def _bind_datetime(connection: LaneConnection, value: datetime | None) -> Any:
    process = _datetime_processor(connection, 0)
    return value if process is None or value is None else process(value)


def _result_datetime(connection: LaneConnection, value: Any) -> datetime | None:
    process = _datetime_processor(connection, 1)
    return value if process is None else process(value)


@dataclass(frozen=True)
class AnswerContext:
    """What an answer needs to know, read in one query (``trial_id`` None: not this session's)."""

    participant_id: int
    participant_status: str
    study_status: str
    # The stored JSON text (parsed, and cached, by the caller).
    items: str
    trial_id: int | None
    trial_kind: str | None
    attention_expected: dict[str, Any] | None
    answered_already: bool
    answered: int
    total: int


def answer_context(
    connection: LaneConnection, token_hash: str, trial_id: int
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
        items=str(row[3]),
        trial_id=None if row[4] is None else int(row[4]),
        trial_kind=row[5],
        attention_expected=_json(row[6]),
        answered_already=row[7] is not None,
        answered=int(row[9]),
        total=int(row[8]),
    )


def store_new_answer(connection: LaneConnection, values: dict[str, Any]) -> Callable[[], bool]:
    """Mark the participant active and insert the answer; returns ``inserted``, to be called
    after the commit: False if the trial had an answer already (a concurrent first answer won).

    ``values`` are the answer's columns as ``service.studies.sessions`` builds them (ratings as
    a dict, datetimes aware). When ``inserted()`` is False at most the participant's
    ``last_active_at`` was written, which the reference path that then answers writes too. On
    PostgreSQL the two writes are one statement, which also writes nothing unless the session
    is still in progress.
    """
    now = _bind_datetime(connection, values["received_at"])
    postgres = connection.dialect.name == "postgresql"
    if not postgres:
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
    statement = _TOUCH_AND_INSERT_ANSWER if postgres else _INSERT_ANSWER
    return _read_later(connection, _execute(connection, statement, params))


def _read_later(connection: LaneConnection, cursor: Any) -> Callable[[], bool]:
    """Whether ``cursor``'s statement returned a row, as a call for after the commit.

    sqlite3 has stepped the statement already, and its row is read now, before the commit can
    reset it; asyncpg's rows arrived with the statement.
    """
    if connection.dialect.name == "sqlite":
        returned = cursor.fetchone() is not None
        return lambda: returned
    return lambda: cursor.fetchone() is not None


@dataclass(frozen=True)
class AfterCommit(Generic[T]):
    """A unit of work's result whose writes are confirmed only once the commit has returned:
    the caller commits, then keeps ``value`` if ``confirmed()``, else hands the request on."""

    value: T
    confirmed: Callable[[], bool]


def stimulus_cache_key(
    connection: LaneConnection, stimulus_id: int
) -> tuple[str, str, str, str] | None:
    """``(study status, slug, str(study created_at), gait id)`` of a stimulus, None if unknown.

    The same values ``service.studies.stimuli.stimulus_body`` keys its cache with.
    """
    row = _execute(connection, _STIMULUS_KEY, {"stimulus_id": stimulus_id}).fetchone()
    if row is None:
        return None
    return str(row[0]), str(row[1]), str(_result_datetime(connection, row[2])), str(row[3])


@dataclass(frozen=True)
class StudyRow:
    """The study columns a sign-up reads (JSON columns parsed)."""

    id: int
    slug: str
    title: str
    description: str
    status: str
    consent_text: str
    instructions_text: str
    items: list[dict[str, Any]]
    attention_checks: list[dict[str, Any]]
    abandon_after_s: int


def study_for_sign_up(connection: LaneConnection, slug: str) -> StudyRow | None:
    """Study ``slug``, or None if there is none (not locked: ``sign_up_facts`` locks it)."""
    row = _execute(connection, _STUDY, {"slug": slug}).fetchone()
    if row is None:
        return None
    return StudyRow(
        id=int(row[0]), slug=str(row[1]), title=str(row[2]), description=str(row[3]),
        status=str(row[4]), consent_text=str(row[5]), instructions_text=str(row[6]),
        items=_json(row[7]), attention_checks=_json(row[8]),
        abandon_after_s=int(row[9]),
    )


@dataclass(frozen=True)
class SignUpFacts:
    """What a sign-up decides on (see the module docstring)."""

    # The worker has a session in this study already (a resume).
    has_worker: bool
    # A session in progress was last active before the study's abandon cutoff (one to release).
    has_stale_sessions: bool
    # ``(id, name, subset_size)`` of the study's datasets, as the assignment repository's.
    datasets: list[tuple[int, str, int]]
    # ``(dataset_id, stimulus_id, n_allocated)`` of every gait of the study.
    counts: list[tuple[int, int, int]]
    # The study's status under the allocation lock (None: the study is gone).
    study_status: str | None


def sign_up_facts(
    connection: LaneConnection, study: StudyRow, platform: str, worker_id: str, cutoff: datetime
) -> SignUpFacts:
    """The four lookups of a sign-up to ``study``, under the allocation lock.

    PostgreSQL: locks the study's row (held until the unit of work ends), then reads the study's
    status and the four lookups in one statement each. SQLite: the unit of work has held the
    database's write lock since it began, so the status read with ``study`` is current."""
    study_id = study.id
    if connection.dialect.name == "postgresql":
        locked = _execute(connection, _LOCK_STUDY, {"study_id": study_id}).fetchone()
        if locked is None:
            return SignUpFacts(False, False, [], [], None)
        row = _execute(connection, _SIGN_UP_FACTS, {
            "study_id": study_id, "platform": platform, "worker_id": worker_id,
            "cutoff": _bind_datetime(connection, cutoff),
        }).fetchone()
        return SignUpFacts(
            has_worker=bool(row[0]),
            has_stale_sessions=bool(row[1]),
            datasets=[(int(d), str(name), int(k)) for d, name, k in _json(row[2]) or []],
            counts=[(int(d), int(m), int(n)) for d, m, n in _json(row[3]) or []],
            study_status=str(locked[0]),
        )
    worker = _execute(connection, _HAS_WORKER,
                      {"study_id": study_id, "platform": platform, "worker_id": worker_id})
    stale = _execute(connection, _HAS_STALE,
                     {"study_id": study_id, "cutoff": _bind_datetime(connection, cutoff)})
    datasets = _execute(connection, _DATASETS, {"study_id": study_id})
    counts = _execute(connection, _COUNTS, {"study_id": study_id})
    return SignUpFacts(
        has_worker=worker.fetchone() is not None,
        has_stale_sessions=stale.fetchone() is not None,
        datasets=[(int(d), str(name), int(k)) for d, name, k in datasets.fetchall()],
        # Integer columns come back as ints from sqlite3: the rows as they are.
        counts=counts.fetchall(),
        study_status=study.status,
    )


def add_participant(
    connection: LaneConnection,
    participant: dict[str, Any],
    token_hash: str,
    trials: list[dict[str, Any]],
    allocated: list[int],
    now: datetime,
) -> list[int]:
    """Insert a participant (``participant``: its columns), its token and its ``trials`` (in
    position order, each with kind and stimulus_id, attention checks with their instruction and
    expected answer), and raise the allocation counter of each stimulus in ``allocated`` once
    per occurrence; returns the trial ids in order. One statement on PostgreSQL."""
    stamp = _bind_datetime(connection, now)
    if connection.dialect.name == "postgresql":
        raised = Counter(allocated)
        rows = _execute(connection, _ADD_PARTICIPANT, {
            **participant, "now": stamp, "token_hash": token_hash,
            "positions": list(range(len(trials))),
            "kinds": [trial["kind"] for trial in trials],
            "stimulus_ids": [trial["stimulus_id"] for trial in trials],
            "instructions": [trial.get("attention_instruction") for trial in trials],
            # json.dumps, as the other path writes the column: the same text.
            "expected": [json.dumps(trial["attention_expected"])
                         if "attention_expected" in trial else None for trial in trials],
            "raised_ids": list(raised), "raised_by": list(raised.values()),
        }).fetchall()
        return [int(i) for (i,) in rows]
    participant_id = int(_execute(
        connection, _INSERT_PARTICIPANT, {**participant, "now": stamp}
    ).fetchone()[0])
    _execute(connection, _INSERT_TOKEN,
             {"participant_id": participant_id, "token_hash": token_hash, "now": stamp})
    ratings, checks = [], []
    for position, trial in enumerate(trials):
        row = {"participant_id": participant_id, "position": position, **trial}
        if "attention_expected" in trial:
            checks.append({**row, "attention_expected": json.dumps(trial["attention_expected"])})
        else:
            ratings.append(row)
    for text, rows in ((_INSERT_RATING_TRIAL, ratings), (_INSERT_CHECK_TRIAL, checks)):
        if rows:
            _cursor(connection).executemany(_sql(connection, text), rows)
    ids = _execute(connection, _TRIAL_IDS, {"participant_id": participant_id}).fetchall()
    _raise_counts(connection, allocated, +1)
    return [int(i) for (i,) in ids]


def _raise_counts(connection: LaneConnection, stimulus_ids: list[int], delta: int) -> None:
    """Add ``delta`` to ``n_allocated`` of each stimulus, once per occurrence in the list."""
    by_times: dict[int, list[int]] = {}
    for stimulus_id in set(stimulus_ids):
        by_times.setdefault(stimulus_ids.count(stimulus_id), []).append(stimulus_id)
    for times, ids in by_times.items():
        names = [f"id{i}" for i in range(len(ids))]
        text = _RAISE_COUNTS.replace("{ids}", ", ".join(f":{n}" for n in names))
        params: dict[str, Any] = dict(zip(names, sorted(ids), strict=True))
        params["delta"] = delta * times
        _execute(connection, text, params)


@dataclass(frozen=True)
class CompletionContext:
    """What completing a session needs, read in one query."""

    participant_id: int
    participant_status: str
    platform: str
    assignment_id: str | None
    turk_submit_to: str | None
    study_status: str
    slug: str
    completion_code: str
    prolific_completion_url: str | None
    total: int
    answered: int


def completion_context(connection: LaneConnection, token_hash: str) -> CompletionContext | None:
    row = _execute(connection, _COMPLETION_CONTEXT, {"token_hash": token_hash}).fetchone()
    if row is None:
        return None
    return CompletionContext(
        participant_id=int(row[0]), participant_status=str(row[1]), platform=str(row[2]),
        assignment_id=row[3], turk_submit_to=row[4], study_status=str(row[5]),
        slug=str(row[6]), completion_code=str(row[7]), prolific_completion_url=row[8],
        total=int(row[9]), answered=int(row[10]),
    )


def mark_completed(
    connection: LaneConnection, participant_id: int, now: datetime
) -> Callable[[], bool]:
    """Mark a session in progress completed; returns ``marked``, to be called after the
    commit: False if the session was not in progress any more (nothing was written)."""
    params = {"participant_id": participant_id, "now": _bind_datetime(connection, now)}
    return _read_later(connection, _execute(connection, _MARK_COMPLETED, params))


def session_stimuli(
    connection: LaneConnection, token_hash: str
) -> tuple[str, str, str, list[tuple[int, str]]] | None:
    """``(study status, slug, str(created_at), [(stimulus id, gait id), ...])`` of a session's
    trials in order; None for an unknown token (or a session without trials)."""
    rows = _execute(connection, _SESSION_STIMULI, {"token_hash": token_hash}).fetchall()
    if not rows:
        return None
    status, slug, created_at = rows[0][0], rows[0][1], rows[0][2]
    clips = [(int(r[3]), str(r[4])) for r in rows]
    return str(status), str(slug), str(_result_datetime(connection, created_at)), clips
