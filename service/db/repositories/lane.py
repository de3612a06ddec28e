"""Hand-written SQL for the participant lane's common cases (``service.web.participant_lane``).

The ORM repositories are the reference; these few statements do the same work for the requests a
study sends thousands of times (an answer, a stimulus download) at a fraction of the CPU: a
session's unchanging facts read once per process, then one checked update and one insert per
answer, run on the DBAPI cursor of a connection whose transaction SQLAlchemy began (so the
SQLite write lock and its hooks still apply). Values go through the columns' own type
processors, so the rows are exactly what the ORM writes and reads (tested side by side in
tests/test_participant_lane.py).

On PostgreSQL the lane's connections are asyncpg's, driven from these plain functions
(``service.db.awaiting``: each statement suspends the unit of work, not the event loop); each
statement is one round trip, so these functions send as few as the rules allow. An answer is one
writing statement that also checks the session (whose facts a process keeps from the sign-up, or
reads at the first answer it sees), a completion is one statement that reads its context and
marks it, and neither needs a transaction of its own (``LaneDatabase.run``'s ``one_write``). A
group of sign-ups (those of one process waiting for the same study) locks the study's row and
reads it with the four facts in one round trip (a function in ``pg_temp``), and writes the
participants, their tokens, their trials and the counters in one statement: the study's sign-ups
queue on that lock, which is held for the facts' answer, the writes and the commit, where one
statement per table held it for ten round trips per sign-up. On SQLite every statement runs
when executed, on a local file. Both drivers return JSON columns as text, parsed here.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, Generic, TypeVar

import orjson
from sqlalchemy.engine import Connection

from service.db.awaiting import AwaitingConnection
from service.db.base import UtcDateTime
from service.db.models.study import RUNNING_STATUSES, ParticipantStatus

__all__ = [
    "POSTGRES_CONNECTION_SETUP",
    "AfterCommit",
    "CompletionContext",
    "LaneConnection",
    "Newcomer",
    "SessionFacts",
    "SignUpFacts",
    "StudyRow",
    "add_participants",
    "complete_session",
    "complete_sessions",
    "session_stimuli",
    "sessions_facts",
    "stimulus_cache_key",
    "store_new_answer",
    "store_new_answers",
    "study_and_sign_up_facts",
    "study_for_sign_up",
]

T = TypeVar("T")
# What the lane's units of work run on: a SQLite connection of the engine's, or a PostgreSQL
# asyncpg connection used from a greenlet. Both have the engine's ``dialect`` and DBAPI-style
# cursors.
LaneConnection = Connection | AwaitingConnection

# Answer. What a session's answers need that never changes after its sign-up (its participant,
# its study's items, its trials' kinds and expected answers) is read once per process
# (``session_facts``) and kept by the caller; every answer then checks what can change (the
# token still valid: a resume revokes older ones; the session in progress; the study running)
# in its writing statement.
_SESSION_FACTS = """
SELECT k.token_hash, p.id, {items_text},
       (SELECT {trials_json} FROM trial t WHERE t.participant_id = p.id)
FROM session_token k
JOIN participant p ON p.id = k.participant_id
JOIN study s ON s.id = p.study_id
WHERE k.token_hash = :token_hash
"""
# PostgreSQL: the facts of several sessions (a group of answers) in one round trip.
_SESSIONS_FACTS = _SESSION_FACTS.replace(
    "k.token_hash = :token_hash", "k.token_hash = ANY(CAST(:token_hashes AS TEXT[]))"
)
_RUNNING = ", ".join(f"'{status}'" for status in RUNNING_STATUSES)
# The statements that update a session's row find it by its id, and only then test that it is
# still in progress. Written plainly, the test could be served by the index led by the status,
# and a plan made before the tables had statistics read every session in progress through it
# (3,000 of 3,000 in the test); the lane's connections keep a plan until the next ANALYZE. Put
# as IS TRUE, it is the same test, and one that no index serves.
_STILL_IN_PROGRESS = "(participant.status = 'in_progress') IS TRUE"
# The reference path's order (service.studies.sessions.submit_answer): the participant's
# activity first, then the answer; the same lock order on PostgreSQL.
_TOUCH_RUNNING_SESSION = f"""
UPDATE participant SET last_active_at = :received_at
WHERE id = :participant_id AND {_STILL_IN_PROGRESS}
  AND EXISTS (SELECT 1 FROM session_token
              WHERE token_hash = :token_hash AND participant_id = :participant_id)
  AND EXISTS (SELECT 1 FROM study WHERE study.id = participant.study_id
                                    AND study.status IN ({_RUNNING}))
RETURNING id
"""
_ANSWER_COLUMNS = """answer (trial_id, participant_id, ratings, watched_ms, dropped_frames,
                    client_shown_at, client_answered_at, attention_passed, received_at)"""
_ANSWER_VALUES = """:trial_id, :participant_id, {ratings}, :watched_ms, :dropped_frames,
        :client_shown_at, :client_answered_at, :attention_passed, :received_at"""
_INSERT_ANSWER = f"""
INSERT INTO {_ANSWER_COLUMNS}
VALUES ({_ANSWER_VALUES})
ON CONFLICT (trial_id) DO NOTHING
RETURNING id
"""
_COUNT_ANSWERS = "SELECT count(*) FROM answer WHERE participant_id = :participant_id"
# PostgreSQL: all three in one statement (one round trip, atomic without a transaction of its
# own). The update runs first and locks the participant's row; the insert reads its result, so
# a session completed, abandoned or revoked meanwhile gets no answer. The count reads the
# statement's snapshot, from before the insert.
_STORE_ANSWER = f"""
WITH touched AS ({_TOUCH_RUNNING_SESSION}), inserted AS (
    INSERT INTO {_ANSWER_COLUMNS}
    SELECT {_ANSWER_VALUES} FROM touched
    ON CONFLICT (trial_id) DO NOTHING
    RETURNING id
)
SELECT (SELECT count(*) FROM inserted), ({_COUNT_ANSWERS})
"""
# PostgreSQL: a group of answers, each of another session (``store_new_answers``), the same way
# in one statement: one round trip and one commit for all. For a single answer it costs the
# database about 40 % more than ``_STORE_ANSWER`` (``benchmarks/pg_unit_costs.py``), which is
# therefore kept for a group of one. Per answer, the update runs first and locks its
# participant's row; the insert reads its result, so a session completed, abandoned or revoked
# meanwhile gets no answer. The insert joins the update's output by trial, so only an answer
# whose own check passed can be inserted (an update touches a row once, whichever of two answers
# of one participant it joined). The count reads the statement's snapshot, from before the
# insert. The token's and the study's checks are scalar subqueries, each a probe by a unique
# key: as EXISTS they were flattened into joins, and a plan made without statistics then read
# every participant of the study (tested).
_ANSWER_ARRAYS = (
    ("trial_id", "INTEGER"), ("participant_id", "INTEGER"), ("token_hash", "TEXT"),
    ("ratings", "TEXT"), ("watched_ms", "INTEGER"), ("dropped_frames", "INTEGER"),
    ("client_shown_at", "TIMESTAMPTZ"), ("client_answered_at", "TIMESTAMPTZ"),
    ("attention_passed", "BOOLEAN"), ("received_at", "TIMESTAMPTZ"),
)
_UNNEST_ANSWERS = ", ".join(f"CAST(:{name}s AS {kind}[])" for name, kind in _ANSWER_ARRAYS)
_STORE_ANSWERS = f"""
WITH incoming AS (
    SELECT * FROM unnest({_UNNEST_ANSWERS})
        WITH ORDINALITY AS i({", ".join(name for name, _ in _ANSWER_ARRAYS)}, n)
), touched AS (
    UPDATE participant SET last_active_at = i.received_at
    FROM incoming i
    WHERE participant.id = i.participant_id AND {_STILL_IN_PROGRESS}
      AND (SELECT k.participant_id FROM session_token k WHERE k.token_hash = i.token_hash)
          = i.participant_id
      AND (SELECT study.status FROM study WHERE study.id = participant.study_id)
          IN ({_RUNNING})
    RETURNING i.trial_id
), inserted AS (
    INSERT INTO {_ANSWER_COLUMNS}
    SELECT i.trial_id, i.participant_id, CAST(i.ratings AS JSON), i.watched_ms,
           i.dropped_frames, i.client_shown_at, i.client_answered_at, i.attention_passed,
           i.received_at
    FROM incoming i JOIN touched USING (trial_id)
    ON CONFLICT (trial_id) DO NOTHING
    RETURNING trial_id
)
SELECT i.trial_id IN (SELECT trial_id FROM inserted),
       (SELECT count(*) FROM answer a WHERE a.participant_id = i.participant_id)
FROM incoming i
ORDER BY i.n
"""
_STIMULUS_KEY = """
SELECT s.status, s.slug, s.created_at, m.gait_id
FROM stimulus m JOIN study s ON s.id = m.study_id
WHERE m.id = :stimulus_id
"""
# Sign-up. PostgreSQL serialises allocations on the study's row (as require_study does), read
# with the facts under its lock (``_CREATE_SIGN_UP_FACTS``), which is held for the one statement
# of every write and the commit. SQLite's unit of work already holds the database's write lock,
# and reads the study (``_STUDY``) and the facts one statement each.
_STUDY = """
SELECT id, slug, title, description, status, consent_text, instructions_text, items,
       attention_checks, abandon_after_s
FROM study WHERE slug = :slug
"""
_HAS_WORKER = """
SELECT 1 FROM participant
WHERE study_id = :study_id AND platform = :platform AND worker_id = :worker_id
"""
_HAS_STALE = """
SELECT 1 FROM participant
WHERE study_id = :study_id AND status = 'in_progress' AND last_active_at < :cutoff
LIMIT 1
"""
# PostgreSQL: which of a group's workers have a session already, as a JSON array of
# ``[platform, worker_id]``, and whether a session in progress is stale. Each is written so that
# it is planned as an index probe with or without the tables' statistics: the lane's connections
# plan once for all values (``service.db.awaiting``), often while the tables have none, and two
# plans read every participant of the study at every sign-up, under the study's lock (tested
# at 5,000). The workers, written as ``IN (unnest ...)``, were joined to a scan of the study's
# participants; and the stale check, written as EXISTS, became a sequential scan once the table
# had statistics (the planner expects an early match, which never comes while nothing is
# stale). So each worker is one probe of (study, platform, worker id), a LATERAL subquery that
# cannot be flattened into a join; and the stale check reads the oldest session in progress
# from the head of the (status, study, last active) index.
_EXISTING_WORKERS = """
SELECT CAST(json_agg(json_build_array(w.platform, w.worker_id)) AS TEXT)
FROM unnest(CAST(:platforms AS TEXT[]), CAST(:worker_ids AS TEXT[])) AS w(platform, worker_id)
CROSS JOIN LATERAL (SELECT 1 FROM participant p
                    WHERE p.study_id = :study_id AND p.platform = w.platform
                      AND p.worker_id = w.worker_id LIMIT 1) AS found
"""
_OLDEST_IN_PROGRESS = """
SELECT last_active_at FROM participant WHERE study_id = :study_id AND status = 'in_progress'
ORDER BY last_active_at LIMIT 1
"""
# PostgreSQL: the four lookups in one query, the workers, datasets and counts as JSON arrays.
_SIGN_UP_FACTS = f"""
SELECT ({_EXISTING_WORKERS}),
       COALESCE(({_OLDEST_IN_PROGRESS}) < :cutoff, FALSE),
       (SELECT CAST(json_agg(json_build_array(id, name, subset_size) ORDER BY id) AS TEXT)
        FROM dataset WHERE study_id = :study_id),
       (SELECT CAST(json_agg(json_build_array(dataset_id, stimulus_id, n_allocated)
                             ORDER BY stimulus_id) AS TEXT)
        FROM stimulus_allocation WHERE study_id = :study_id)
"""
# ... and the study with them, read under its lock, in one round trip. A study's sign-ups queue
# on the lock (each holds it until its commit), and every round trip under it also waits for a
# busy event loop to resume the unit of work: lock, facts, writes and commit held it for about
# 10 ms under load. The lookups must see every allocation committed before the lock was granted;
# one SQL statement reads with the snapshot taken before it waited, but each statement of a
# VOLATILE PL/pgSQL function takes a fresh one. So a function locks the study's row, found by
# its slug (the columns a sign-up needs come with it: one round trip, where reading the study
# first cost another), then runs the lookups: created per connection in pg_temp
# (``POSTGRES_CONNECTION_SETUP``) from the same SQL, so there is no schema object to migrate and
# no second copy of the lookups. No row when there is no such study.


def _sign_up_lookups(study_id: str, platforms: str, worker_ids: str, cutoff: str) -> str:
    """``_SIGN_UP_FACTS`` with these SQL expressions for its parameters."""
    text = _SIGN_UP_FACTS
    for name, value in ((":study_id", study_id), (":platforms", platforms),
                        (":worker_ids", worker_ids), (":cutoff", cutoff)):
        text = text.replace(name, value)
    return text


_CREATE_SIGN_UP_FACTS = f"""
CREATE FUNCTION pg_temp.lane_sign_up_facts(text, text[], text[], timestamptz)
RETURNS TABLE (out_id integer, out_slug text, out_title text, out_description text,
               out_status text, out_consent_text text, out_instructions_text text,
               out_items text, out_attention_checks text, out_abandon_after_s integer,
               out_workers text, out_has_stale boolean, out_datasets text, out_counts text)
LANGUAGE plpgsql VOLATILE AS $function$
#variable_conflict use_column
DECLARE
    locked record;
BEGIN
    SELECT id, CAST(slug AS TEXT) AS slug, CAST(title AS TEXT) AS title, description,
           CAST(status AS TEXT) AS status, consent_text, instructions_text,
           CAST(items AS TEXT) AS items, CAST(attention_checks AS TEXT) AS attention_checks,
           abandon_after_s
    INTO locked FROM study WHERE slug = $1 FOR UPDATE;
    IF NOT FOUND THEN
        RETURN;
    END IF;
    RETURN QUERY SELECT locked.id, locked.slug, locked.title, locked.description, locked.status,
                        locked.consent_text, locked.instructions_text, locked.items,
                        locked.attention_checks, locked.abandon_after_s, facts.*
    FROM ({_sign_up_lookups("locked.id", "$2", "$3",
                            "($4 - make_interval(secs => locked.abandon_after_s))")}) AS facts;
END
$function$
"""
_LOCKED_SIGN_UP_FACTS = (
    "SELECT * FROM pg_temp.lane_sign_up_facts(:slug, :platforms, :worker_ids, :now)"
)
# What every lane connection to PostgreSQL runs once, when it is opened.
POSTGRES_CONNECTION_SETUP = (_CREATE_SIGN_UP_FACTS,)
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
VALUES (:participant_id, :position, :kind, :stimulus_id, :attention_instruction,
        :attention_expected)
"""
_TRIAL_IDS = "SELECT id FROM trial WHERE participant_id = :participant_id ORDER BY position"
_RAISE_COUNTS = """
UPDATE stimulus_allocation SET n_allocated = n_allocated + :delta WHERE stimulus_id IN ({ids})
"""
# PostgreSQL: the writes of a group of sign-ups in one statement (one round trip under the
# study's lock): the participants, their tokens, their trials (unnested from arrays, matched to
# their participant by (platform, worker_id), unique in a study) and the allocation counters;
# returns every trial with its participant's key and id, in position order.
_ADD_PARTICIPANTS = """
WITH incoming AS (
    SELECT * FROM unnest(
        CAST(:dataset_ids AS INTEGER[]), CAST(:platforms AS TEXT[]), CAST(:worker_ids AS TEXT[]),
        CAST(:assignment_ids AS TEXT[]), CAST(:hit_ids AS TEXT[]),
        CAST(:turk_submit_tos AS TEXT[]), CAST(:prolific_study_ids AS TEXT[]),
        CAST(:prolific_session_ids AS TEXT[]), CAST(:statuses AS TEXT[]),
        CAST(:user_agents AS TEXT[]), CAST(:token_hashes AS TEXT[])
    ) AS i(dataset_id, platform, worker_id, assignment_id, hit_id, turk_submit_to,
           prolific_study_id, prolific_session_id, status, user_agent, token_hash)
), new_participants AS (
    INSERT INTO participant (study_id, dataset_id, platform, worker_id, assignment_id, hit_id,
                             turk_submit_to, prolific_study_id, prolific_session_id, status,
                             user_agent, started_at, last_active_at)
    SELECT :study_id, dataset_id, platform, worker_id, assignment_id, hit_id, turk_submit_to,
           prolific_study_id, prolific_session_id, status, user_agent, :now, :now
    FROM incoming
    RETURNING id, platform, worker_id
), new_tokens AS (
    INSERT INTO session_token (participant_id, token_hash, created_at)
    SELECT p.id, i.token_hash, :now
    FROM new_participants p JOIN incoming i USING (platform, worker_id)
), new_trials AS (
    INSERT INTO trial (participant_id, position, kind, stimulus_id, attention_instruction,
                       attention_expected)
    SELECT p.id, t.position, t.kind, t.stimulus_id, t.instruction, CAST(t.expected AS JSON)
    FROM unnest(CAST(:trial_platforms AS TEXT[]), CAST(:trial_worker_ids AS TEXT[]),
                CAST(:positions AS INTEGER[]), CAST(:kinds AS TEXT[]),
                CAST(:stimulus_ids AS INTEGER[]), CAST(:instructions AS TEXT[]),
                CAST(:expected AS TEXT[]))
         AS t(platform, worker_id, position, kind, stimulus_id, instruction, expected)
    JOIN new_participants p USING (platform, worker_id)
    RETURNING id, participant_id, position
), raised AS (
    UPDATE stimulus_allocation SET n_allocated = n_allocated + r.delta
    FROM unnest(CAST(:raised_ids AS INTEGER[]), CAST(:raised_by AS INTEGER[])) AS r(id, delta)
    WHERE stimulus_allocation.stimulus_id = r.id
)
SELECT p.platform, p.worker_id, p.id, t.id
FROM new_trials t JOIN new_participants p ON p.id = t.participant_id
ORDER BY t.participant_id, t.position
"""
# Completion.
_COMPLETION_CONTEXT = """
SELECT p.id AS participant_id, p.status AS participant_status, p.platform, p.assignment_id,
       p.turk_submit_to, s.status AS study_status, s.slug, s.completion_code,
       s.prolific_completion_url,
       (SELECT count(*) FROM trial WHERE trial.participant_id = p.id) AS total,
       (SELECT count(*) FROM answer WHERE answer.participant_id = p.id) AS answered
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
# PostgreSQL: the context and the mark in one statement (one round trip, atomic without a
# transaction of its own). The update's conditions are ``_may_complete``'s on the context, and
# the participant's status once more on its current row, so it marks only a session that the
# context says may complete and that nothing completed or abandoned meanwhile.
_MARK_MAY_COMPLETE = f"""marked AS (
    UPDATE participant SET status = 'completed', completed_at = :now, last_active_at = :now
    FROM context c
    WHERE participant.id = c.participant_id AND {_STILL_IN_PROGRESS}
      AND c.participant_status = 'in_progress' AND c.study_status IN ({_RUNNING})
      AND c.answered >= c.total
    RETURNING participant.id
)"""
_COMPLETE_SESSION = f"""
WITH context AS ({_COMPLETION_CONTEXT}), {_MARK_MAY_COMPLETE}
SELECT 1, c.*, EXISTS (SELECT 1 FROM marked) FROM context c
"""
# The same for several sessions (a group, ``LaneDatabase.complete``), each token probed by its
# unique index (a LATERAL with LIMIT 1), its row numbered by its place in the array.
_COMPLETE_SESSIONS = f"""
WITH context AS (
    SELECT h.n, c.*
    FROM unnest(CAST(:token_hashes AS TEXT[])) WITH ORDINALITY AS h(token_hash, n)
    CROSS JOIN LATERAL ({_COMPLETION_CONTEXT.replace(":token_hash", "h.token_hash")} LIMIT 1) c
), {_MARK_MAY_COMPLETE}
SELECT c.*, c.participant_id IN (SELECT id FROM marked) FROM context c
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
# PostgreSQL: the same for several sessions at once (a group, ``LaneDatabase.session_stimuli``),
# each token probed by its unique index whatever the plan (a LATERAL with LIMIT 1 is never
# flattened into a join), its rows numbered by its place in the array.
_SESSIONS_STIMULI = """
SELECT h.n, s.status, s.slug, s.created_at, t.stimulus_id, m.gait_id
FROM unnest(CAST(:token_hashes AS TEXT[])) WITH ORDINALITY AS h(token_hash, n)
CROSS JOIN LATERAL (
    SELECT k.participant_id FROM session_token k WHERE k.token_hash = h.token_hash LIMIT 1
) k
JOIN participant p ON p.id = k.participant_id
JOIN study s ON s.id = p.study_id
JOIN trial t ON t.participant_id = p.id
JOIN stimulus m ON m.id = t.stimulus_id
ORDER BY h.n, t.position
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
        # The study's items as their stored text on both databases: the caller parses each
        # distinct text once.
        found = found.replace("{items_text}", "CAST(s.items AS TEXT)" if postgres else "s.items")
        found = found.replace(
            "{trials_json}",
            "CAST(json_agg(json_build_array(t.id, t.kind, t.attention_expected)) AS TEXT)"
            if postgres else
            "json_group_array(json_array(t.id, t.kind, json(t.attention_expected)))"
        )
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
class SessionFacts:
    """What a session's answers need that never changes after its sign-up."""

    participant_id: int
    # The study's items, their stored JSON text (parsed, and cached, by the caller).
    items: str
    # Trial id -> (kind, expected answer of an attention check, else None).
    trials: dict[int, tuple[str, dict[str, Any] | None]]


def sessions_facts(
    connection: LaneConnection, token_hashes: list[str]
) -> dict[str, SessionFacts]:
    """The sessions of tokens ``token_hashes`` that exist, by token hash: one statement on
    PostgreSQL, one per token on SQLite."""
    if connection.dialect.name == "postgresql":
        rows = _execute(connection, _SESSIONS_FACTS, {"token_hashes": token_hashes}).fetchall()
    else:
        rows = [row for token_hash in token_hashes if (row := _execute(
            connection, _SESSION_FACTS, {"token_hash": token_hash}).fetchone()) is not None]
    return {
        str(token_hash): SessionFacts(
            participant_id=int(participant_id),
            items=str(items),
            trials={int(trial_id): (str(kind), expected)
                    for trial_id, kind, expected in _json(trials) or []},
        )
        for token_hash, participant_id, items, trials in rows
    }


def store_new_answer(
    connection: LaneConnection, token_hash: str, values: dict[str, Any]
) -> int | None:
    """Mark the participant active and insert the answer, if the session of ``token_hash``
    may still answer; returns how many answers the session has with this one, or None when
    nothing was inserted: the session stopped being in progress, its token was revoked, its
    study stopped running, or the trial had an answer already (a concurrent first answer won).

    ``values`` are the answer's columns as ``service.studies.sessions`` builds them (ratings as
    a dict, datetimes aware). When None is returned, at most the participant's
    ``last_active_at`` was written, which the reference path that then answers writes too.
    """
    return store_new_answers(connection, [(token_hash, values)])[0]


def store_new_answers(
    connection: LaneConnection, answers: list[tuple[str, dict[str, Any]]]
) -> list[int | None]:
    """``store_new_answer`` for each ``(token_hash, values)``, each of a different session:
    one statement on PostgreSQL (``_STORE_ANSWERS``), three per answer on SQLite."""
    params = [{
        **values,
        "token_hash": token_hash,
        # json.dumps is what SQLAlchemy's JSON type writes on both databases: the same text.
        "ratings": json.dumps(values["ratings"]),
        "client_shown_at": _bind_datetime(connection, values["client_shown_at"]),
        "client_answered_at": _bind_datetime(connection, values["client_answered_at"]),
        "received_at": _bind_datetime(connection, values["received_at"]),
    } for token_hash, values in answers]
    if connection.dialect.name == "postgresql":
        if len(params) == 1:
            rows = _execute(connection, _STORE_ANSWER, params[0]).fetchall()
        else:
            columns = {f"{name}s": [answer[name] for answer in params]
                       for name, _ in _ANSWER_ARRAYS}
            rows = _execute(connection, _STORE_ANSWERS, columns).fetchall()
        return [int(before) + 1 if inserted else None for inserted, before in rows]
    return [_store_new_answer_sqlite(connection, answer) for answer in params]


def _store_new_answer_sqlite(connection: LaneConnection, params: dict[str, Any]) -> int | None:
    if _execute(connection, _TOUCH_RUNNING_SESSION, params).fetchone() is None:
        return None
    if _execute(connection, _INSERT_ANSWER, params).fetchone() is None:
        return None
    return int(_execute(connection, _COUNT_ANSWERS, params).fetchone()[0])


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
    # The items' stored JSON text, as ``SessionFacts.items`` (it keys the parsed items' cache).
    items_text: str
    attention_checks: list[dict[str, Any]]
    abandon_after_s: int


def study_for_sign_up(connection: LaneConnection, slug: str) -> StudyRow | None:
    """Study ``slug``, or None if there is none (not locked)."""
    row = _execute(connection, _STUDY, {"slug": slug}).fetchone()
    return None if row is None else _study_row(row)


def _study_row(row: Any) -> StudyRow:
    # ``_STUDY``'s columns, in its order (also the first ten of ``_LOCKED_SIGN_UP_FACTS``).
    return StudyRow(
        id=int(row[0]), slug=str(row[1]), title=str(row[2]), description=str(row[3]),
        status=str(row[4]), consent_text=str(row[5]), instructions_text=str(row[6]),
        items=_json(row[7]), items_text=str(row[7]), attention_checks=_json(row[8]),
        abandon_after_s=int(row[9]),
    )


@dataclass(frozen=True)
class SignUpFacts:
    """What a sign-up decides on (see the module docstring)."""

    # The ``(platform, worker_id)`` of those asked about with a session in this study already
    # (a resume).
    existing_workers: frozenset[tuple[str, str]]
    # A session in progress was last active before the study's abandon cutoff (one to release).
    has_stale_sessions: bool
    # ``(id, name, subset_size)`` of the study's datasets, as the assignment repository's.
    datasets: list[tuple[int, str, int]]
    # ``(dataset_id, stimulus_id, n_allocated)`` of every gait of the study.
    counts: list[tuple[int, int, int]]


def study_and_sign_up_facts(
    connection: LaneConnection, slug: str, workers: list[tuple[str, str]], now: datetime
) -> tuple[StudyRow, SignUpFacts] | None:
    """Study ``slug`` and the four lookups of sign-ups to it by ``workers`` (``(platform,
    worker_id)``) at ``now``, under the allocation lock (so the study's status is the one that
    decides); None if there is no such study.

    PostgreSQL: locks the study's row (held until the unit of work ends), then reads the study
    and the four lookups, in one round trip (``_CREATE_SIGN_UP_FACTS``). SQLite: the unit of
    work has held the database's write lock since it began, so the study and the lookups are
    read one after another."""
    if connection.dialect.name == "postgresql":
        row = _execute(connection, _LOCKED_SIGN_UP_FACTS, {
            "slug": slug,
            "platforms": [platform for platform, _ in workers],
            "worker_ids": [worker_id for _, worker_id in workers],
            "now": _bind_datetime(connection, now),
        }).fetchone()
        if row is None:
            return None
        return _study_row(row), SignUpFacts(
            existing_workers=frozenset((str(p), str(w)) for p, w in _json(row[10]) or []),
            has_stale_sessions=bool(row[11]),
            datasets=[(int(d), str(name), int(k)) for d, name, k in _json(row[12]) or []],
            counts=[(int(d), int(m), int(n)) for d, m, n in _json(row[13]) or []],
        )
    found = study_for_sign_up(connection, slug)
    if found is None:
        return None
    study_id = found.id
    cutoff = _bind_datetime(connection, now - timedelta(seconds=found.abandon_after_s))
    existing = frozenset(
        (platform, worker_id) for platform, worker_id in workers
        if _execute(connection, _HAS_WORKER, {
            "study_id": study_id, "platform": platform, "worker_id": worker_id,
        }).fetchone() is not None
    )
    stale = _execute(connection, _HAS_STALE, {"study_id": study_id, "cutoff": cutoff})
    datasets = _execute(connection, _DATASETS, {"study_id": study_id})
    counts = _execute(connection, _COUNTS, {"study_id": study_id})
    return found, SignUpFacts(
        existing_workers=existing,
        has_stale_sessions=stale.fetchone() is not None,
        datasets=[(int(d), str(name), int(k)) for d, name, k in datasets.fetchall()],
        # Integer columns come back as ints from sqlite3: the rows as they are.
        counts=counts.fetchall(),
    )


@dataclass(frozen=True)
class Newcomer:
    """A new participant of a sign-up, as ``add_participants`` writes it."""

    # Its columns (``service.studies.sessions.participant_values``), timestamps aside.
    participant: dict[str, Any]
    token_hash: str
    # In position order, each with kind and stimulus_id, attention checks with their
    # instruction and expected answer.
    trials: list[dict[str, Any]]
    # The stimuli whose allocation counters rise, once per occurrence.
    allocated: list[int]


def add_participants(
    connection: LaneConnection, newcomers: list[Newcomer], now: datetime
) -> list[tuple[int, list[int]]]:
    """Insert each newcomer (of one study): the participant, its token and its trials, and raise
    the allocation counters; returns each one's participant id and trial ids (in position
    order). One statement on PostgreSQL, whatever the number of newcomers."""
    if not newcomers:
        return []
    stamp = _bind_datetime(connection, now)
    if connection.dialect.name != "postgresql":
        return [_add_participant_sqlite(connection, newcomer, stamp) for newcomer in newcomers]
    people = [newcomer.participant for newcomer in newcomers]
    keys = [(person["platform"], person["worker_id"]) for person in people]
    trials = [(key, position, trial) for key, newcomer in zip(keys, newcomers, strict=True)
              for position, trial in enumerate(newcomer.trials)]
    raised = Counter(stimulus for newcomer in newcomers for stimulus in newcomer.allocated)

    def column(name: str) -> list[Any]:
        return [person[name] for person in people]

    rows = _execute(connection, _ADD_PARTICIPANTS, {
        "study_id": people[0]["study_id"], "now": stamp,
        "dataset_ids": column("dataset_id"), "platforms": column("platform"),
        "worker_ids": column("worker_id"), "assignment_ids": column("assignment_id"),
        "hit_ids": column("hit_id"), "turk_submit_tos": column("turk_submit_to"),
        "prolific_study_ids": column("prolific_study_id"),
        "prolific_session_ids": column("prolific_session_id"), "statuses": column("status"),
        "user_agents": column("user_agent"),
        "token_hashes": [newcomer.token_hash for newcomer in newcomers],
        "trial_platforms": [key[0] for key, _, _ in trials],
        "trial_worker_ids": [key[1] for key, _, _ in trials],
        "positions": [position for _, position, _ in trials],
        "kinds": [trial["kind"] for _, _, trial in trials],
        "stimulus_ids": [trial["stimulus_id"] for _, _, trial in trials],
        "instructions": [trial.get("attention_instruction") for _, _, trial in trials],
        # json.dumps, as the other path writes the column: the same text.
        "expected": [json.dumps(trial["attention_expected"])
                     if "attention_expected" in trial else None for _, _, trial in trials],
        "raised_ids": list(raised), "raised_by": list(raised.values()),
    }).fetchall()
    participant_ids: dict[tuple[str, str], int] = {}
    trial_ids: dict[tuple[str, str], list[int]] = {key: [] for key in keys}
    for platform, worker_id, participant_id, trial_id in rows:
        participant_ids[(str(platform), str(worker_id))] = int(participant_id)
        trial_ids[(str(platform), str(worker_id))].append(int(trial_id))
    return [(participant_ids[key], trial_ids[key]) for key in keys]


def _add_participant_sqlite(
    connection: LaneConnection, newcomer: Newcomer, stamp: Any
) -> tuple[int, list[int]]:
    participant_id = int(_execute(
        connection, _INSERT_PARTICIPANT, {**newcomer.participant, "now": stamp}
    ).fetchone()[0])
    _execute(connection, _INSERT_TOKEN,
             {"participant_id": participant_id, "token_hash": newcomer.token_hash, "now": stamp})
    ratings, checks = [], []
    for position, trial in enumerate(newcomer.trials):
        row = {"participant_id": participant_id, "position": position, **trial}
        if "attention_expected" in trial:
            checks.append({**row, "attention_expected": json.dumps(trial["attention_expected"])})
        else:
            ratings.append(row)
    for text, rows in ((_INSERT_RATING_TRIAL, ratings), (_INSERT_CHECK_TRIAL, checks)):
        if rows:
            _cursor(connection).executemany(_sql(connection, text), rows)
    ids = _execute(connection, _TRIAL_IDS, {"participant_id": participant_id}).fetchall()
    _raise_counts(connection, newcomer.allocated, +1)
    return participant_id, [int(i) for (i,) in ids]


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


def complete_session(
    connection: LaneConnection, token_hash: str, now: datetime
) -> tuple[CompletionContext, Callable[[], bool]] | None:
    """Mark the session of ``token_hash`` completed if it may complete (``_may_complete``: in
    progress, its study running, every trial answered): its context, and ``marked``, to be
    called after the commit (False: it was completed or abandoned meanwhile, nothing written).
    None, having written nothing, for an unknown token or a session that may not complete.
    One statement on PostgreSQL (``_COMPLETE_SESSION``), two on SQLite."""
    if connection.dialect.name == "postgresql":
        found = complete_sessions(connection, [token_hash], now)[0]
        if found is None:
            return None
        context, marked = found
        return context, lambda: marked
    stamp = _bind_datetime(connection, now)
    row = _execute(connection, _COMPLETION_CONTEXT, {"token_hash": token_hash}).fetchone()
    if row is None or not _may_complete(context := _completion_context(row)):
        return None
    params = {"participant_id": context.participant_id, "now": stamp}
    return context, _read_later(connection, _execute(connection, _MARK_COMPLETED, params))


def complete_sessions(
    connection: LaneConnection, token_hashes: list[str], now: datetime
) -> list[tuple[CompletionContext, bool] | None]:
    """PostgreSQL: ``complete_session`` for each of ``token_hashes``, each of a different
    session, in one statement (``_COMPLETE_SESSION`` for one, ``_COMPLETE_SESSIONS`` for
    more): per token its context and whether it was marked (final once the statement has
    returned: it is its own transaction), or None, having written nothing."""
    stamp = _bind_datetime(connection, now)
    if len(token_hashes) == 1:
        rows = _execute(connection, _COMPLETE_SESSION,
                        {"token_hash": token_hashes[0], "now": stamp}).fetchall()
    else:
        rows = _execute(connection, _COMPLETE_SESSIONS,
                        {"token_hashes": token_hashes, "now": stamp}).fetchall()
    found: list[tuple[CompletionContext, bool] | None] = [None] * len(token_hashes)
    for row in rows:  # (its place from 1, the context's 11 columns, marked)
        context = _completion_context(row[1:])
        if _may_complete(context):
            found[int(row[0]) - 1] = (context, bool(row[12]))
    return found


def _completion_context(row: Any) -> CompletionContext:
    return CompletionContext(
        participant_id=int(row[0]), participant_status=str(row[1]), platform=str(row[2]),
        assignment_id=row[3], turk_submit_to=row[4], study_status=str(row[5]),
        slug=str(row[6]), completion_code=str(row[7]), prolific_completion_url=row[8],
        total=int(row[9]), answered=int(row[10]),
    )


def _may_complete(context: CompletionContext) -> bool:
    """The reference's rule for completing (``service.studies.sessions``), on the context."""
    return (context.participant_status == ParticipantStatus.IN_PROGRESS.value
            and context.study_status in RUNNING_STATUSES and context.answered >= context.total)


SessionStimuli = tuple[str, str, str, list[tuple[int, str]]]


def session_stimuli(connection: LaneConnection, token_hash: str) -> SessionStimuli | None:
    """``(study status, slug, str(created_at), [(stimulus id, gait id), ...])`` of a session's
    trials in order; None for an unknown token (or a session without trials)."""
    rows = _execute(connection, _SESSION_STIMULI, {"token_hash": token_hash}).fetchall()
    return _session_stimuli(connection, rows)


def sessions_stimuli(
    connection: LaneConnection, token_hashes: list[str]
) -> list[SessionStimuli | None]:
    """``session_stimuli`` of each of ``token_hashes``, in their order: one statement on
    PostgreSQL (``_SESSIONS_STIMULI``), one per token on SQLite."""
    if connection.dialect.name != "postgresql":
        return [session_stimuli(connection, token_hash) for token_hash in token_hashes]
    rows_of: list[list[Any]] = [[] for _ in token_hashes]
    for row in _execute(connection, _SESSIONS_STIMULI, {"token_hashes": token_hashes}).fetchall():
        rows_of[int(row[0]) - 1].append(row[1:])  # (its place from 1, _SESSION_STIMULI's row)
    return [_session_stimuli(connection, rows) for rows in rows_of]


def _session_stimuli(connection: LaneConnection, rows: list[Any]) -> SessionStimuli | None:
    # ``_SESSION_STIMULI``'s rows: study status, slug, created_at, stimulus id, gait id.
    if not rows:
        return None
    status, slug, created_at = rows[0][0], rows[0][1], rows[0][2]
    clips = [(int(r[3]), str(r[4])) for r in rows]
    return str(status), str(slug), str(_result_datetime(connection, created_at)), clips
