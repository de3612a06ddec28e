"""The common cases of the participant's journey, on a bare connection: the lane's use cases.

``service.studies.sessions`` is the reference and answers every case. These functions answer
only the cases a study sends thousands of times, with a few hand-written statements
(``service.db.repositories.lane``) instead of the ORM:

* a sign-up of a new worker to an open study with no stale session to release;
* a first answer to a trial of a session in progress in an open or paused study;
* the completion of a session in progress whose trials are all answered.

For anything else they return None having written nothing the caller will keep (it rolls the
unit of work back), and the caller hands the request to the reference path. An answer that its
statement did not store (the session may no longer answer, or a concurrent first answer won) and
a completion not confirmed (``AfterCommit``) are handed on too, having kept at most the
participant's activity time, which the reference path writes as well.
So every error and every rare path (a resume, a release, a duplicate, a conflict) keeps one
implementation and one message. The rules and the values written are the reference's: the
allocation policy, the answer's columns (``answer_values``), the session view
(``session_view``) and the completion (``completion_for``) are shared, and tests compare the
rows both paths write.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import orjson

from service.core.study.assignment import allocate
from service.core.study.design import Item, items_from_json, validate_ratings
from service.db.models.study import StudyStatus
from service.db.repositories import lane as lane_repo
from service.db.repositories.assignment import dataset_states_from, seeded_rng
from service.errors import Unprocessable
from service.studies import sessions
from service.studies.tokens import hash_token, new_token

__all__ = [
    "AnswerRequest",
    "try_complete",
    "try_complete_many",
    "try_sign_up",
    "try_sign_ups",
    "try_store_new_answers",
]


def try_sign_up(
    connection: lane_repo.LaneConnection, slug: str, sign_up: sessions.SignUp, now: datetime
) -> sessions.SessionView | None:
    """Allocate a new worker's session in study ``slug``, or None (nothing to keep)."""
    views = try_sign_ups(connection, slug, [sign_up], now)
    return None if views is None else views[0]


def try_sign_ups(
    connection: lane_repo.LaneConnection, slug: str, sign_ups: list[sessions.SignUp],
    now: datetime,
) -> list[sessions.SessionView | None] | None:
    """Allocate the sessions of new workers in study ``slug``, under one lock: each one's view,
    or None for each to hand on (a preview, a resume, the same worker twice in the group, an
    invalid sign-up); None for all of them when the study takes none (closed, stale sessions to
    release first). The allocations are computed one after another, each on the counts the ones
    before it raised, as if they had come one at a time."""
    views: list[sessions.SessionView | None] = [None] * len(sign_ups)
    candidates: list[tuple[int, sessions.SignUp, str]] = []
    for index, sign_up in enumerate(sign_ups):
        if sessions.is_mturk_preview(sign_up):
            continue
        try:
            candidates.append((index, sign_up, sessions.check_sign_up(sign_up)))
        except Unprocessable:
            continue  # the reference answers it
    if not candidates:
        return views
    found = lane_repo.study_and_sign_up_facts(
        connection, slug, [(sign_up.platform, worker) for _, sign_up, worker in candidates], now
    )
    if found is None:
        return None
    study, facts = found
    if study.status != StudyStatus.OPEN.value:
        return None  # not open (closed, paused, a draft): the reference says so
    if facts.has_stale_sessions:
        return None  # the reference releases them first
    checks = list(study.attention_checks)
    counts = list(facts.counts)
    row_of = {stimulus_id: row for row, (_, stimulus_id, _) in enumerate(counts)}
    taken = set(facts.existing_workers)  # a resume: the reference resumes it
    rng = seeded_rng(None)
    newcomers: list[lane_repo.Newcomer] = []
    # Per newcomer: its sign-up's index and its token.
    planned: list[tuple[int, str]] = []
    for index, sign_up, worker_id in candidates:
        if (sign_up.platform, worker_id) in taken:
            continue
        try:
            allocation = allocate(dataset_states_from(facts.datasets, counts), len(checks), rng)
        except ValueError:
            continue  # the reference answers the conflict
        taken.add((sign_up.platform, worker_id))
        for stimulus_id, times in Counter(allocation.stimulus_ids).items():
            dataset_id, _, n_allocated = counts[row_of[stimulus_id]]
            counts[row_of[stimulus_id]] = (dataset_id, stimulus_id, n_allocated + times)
        token = new_token()
        newcomers.append(lane_repo.Newcomer(
            sessions.participant_values(study.id, allocation.dataset_id, sign_up, worker_id),
            hash_token(token), sessions.planned_trials(allocation, checks),
            list(allocation.stimulus_ids),
        ))
        planned.append((index, token))
    written = lane_repo.add_participants(connection, newcomers, now)
    names = {id_: name for id_, name, _ in facts.datasets}
    items = _items(study.items_text)
    learnt: dict[str, _Session] = {}
    for (index, token), newcomer, (participant_id, trial_ids) in zip(
        planned, newcomers, written, strict=True
    ):
        # The new session's facts, kept for its answers to this process: the first one then
        # needs no statement to read them. Kept before the commit; should it fail, nobody
        # holds the token, and every answer's own statement checks its token anyway.
        learnt[newcomer.token_hash] = _Session(participant_id, items, {
            trial_id: (row["kind"], row.get("attention_expected"))
            for trial_id, row in zip(trial_ids, newcomer.trials, strict=True)
        })
        new_trials = [
            sessions.NewTrial(trial_id, position, row["kind"], row["stimulus_id"],
                              row.get("attention_instruction"))
            for position, (trial_id, row) in enumerate(
                zip(trial_ids, newcomer.trials, strict=True)
            )
        ]
        dataset_name = names[newcomer.participant["dataset_id"]]
        views[index] = sessions.new_session_view(study, dataset_name, new_trials, token=token)
    _keep_sessions(learnt)
    return views


@dataclass(frozen=True)
class AnswerRequest:
    """An answer the lane was sent: to trial ``trial_id`` of the session of ``token``,
    received at ``now``."""

    token: str
    trial_id: int
    answer_in: sessions.AnswerIn
    now: datetime


def try_store_new_answers(
    connection: lane_repo.LaneConnection, requests: list[AnswerRequest]
) -> list[sessions.AnswerOutcome | None]:
    """Store each request's first answer to its trial, each of a different session (tokens
    distinct): on PostgreSQL the unknown sessions' facts in one statement and the answers in
    another, whatever their number. Per request its outcome, or None (nothing to keep: an
    unknown token or trial, invalid ratings, a session that may not answer, an answered trial;
    the reference path tells which)."""
    hashes = [hash_token(request.token)
              if len(request.token) in sessions.TOKEN_LENGTHS else None for request in requests]
    _learn_sessions(connection, [h for h in hashes if h is not None and h not in _sessions])
    outcomes: list[sessions.AnswerOutcome | None] = [None] * len(requests)
    # Per answer to store: its request's index, its session's trial count.
    planned: list[tuple[int, int]] = []
    writes: list[tuple[str, dict[str, Any]]] = []
    for index, (request, token_hash) in enumerate(zip(requests, hashes, strict=True)):
        session = None if token_hash is None else _sessions.get(token_hash)
        values = None if session is None else _answer_values(session, request)
        if token_hash is not None and session is not None and values is not None:
            planned.append((index, len(session.trials)))
            writes.append((token_hash, values))
    stored = lane_repo.store_new_answers(connection, writes) if writes else []
    for (index, total), answered in zip(planned, stored, strict=True):
        if answered is not None:
            request = requests[index]
            outcomes[index] = sessions.AnswerOutcome(
                created=True, trial_id=request.trial_id, received_at=request.now,
                answered=answered, total=total,
            )
    return outcomes


def _answer_values(session: _Session, request: AnswerRequest) -> dict[str, Any] | None:
    """The answer's columns, or None when the lane leaves it to the reference (a trial not of
    this session, invalid ratings or watch time)."""
    if request.trial_id not in session.trials or request.answer_in.watched_ms < 0:
        return None
    try:
        ratings = validate_ratings(session.items, request.answer_in.ratings)
    except ValueError:
        return None
    kind, expected = session.trials[request.trial_id]
    return sessions.answer_values(request.trial_id, kind, expected, session.participant_id,
                                  ratings, request.answer_in, request.now)


@dataclass(frozen=True)
class _Session:
    """A session's facts that never change after its sign-up (``lane_repo.SessionFacts``),
    with its study's items parsed."""

    participant_id: int
    items: tuple[Item, ...]
    trials: dict[int, tuple[str, dict[str, Any] | None]]


# Token hash -> the session's facts, for every session this process has signed up or answered
# for: its answers then cost one statement (on PostgreSQL one round trip) instead of two. Nothing
# in them can change; what can (a revoked token, the session's or the study's status) every
# answer's own statement checks. The oldest go first when full; a completion removes its own.
_SESSIONS_MAX = 10_000
_sessions: dict[str, _Session] = {}
_sessions_lock = threading.Lock()  # a test may run event loops in several threads


def _learn_sessions(connection: lane_repo.LaneConnection, token_hashes: list[str]) -> None:
    """Read and keep the facts of the sessions of ``token_hashes`` (unknown tokens stay out)."""
    if not token_hashes:
        return
    _keep_sessions({
        token_hash: _Session(facts.participant_id, _items(facts.items), facts.trials)
        for token_hash, facts in lane_repo.sessions_facts(connection, token_hashes).items()
    })


def _keep_sessions(learnt: dict[str, _Session]) -> None:
    with _sessions_lock:
        for token_hash, session in learnt.items():
            if len(_sessions) >= _SESSIONS_MAX:
                del _sessions[next(iter(_sessions))]
            _sessions[token_hash] = session


def _forget_session(token_hash: str) -> None:
    with _sessions_lock:
        _sessions.pop(token_hash, None)


_ITEMS_CACHE_MAX = 256
_items_cache: dict[str, tuple[Item, ...]] = {}


def _items(stored: str) -> tuple[Item, ...]:
    """A study's items from their stored JSON text, parsed once per distinct text (every
    session needs them)."""
    found = _items_cache.get(stored)
    if found is None:
        if len(_items_cache) >= _ITEMS_CACHE_MAX:
            _items_cache.clear()
        found = _items_cache[stored] = items_from_json(orjson.loads(stored))
    return found


def try_complete(
    connection: lane_repo.LaneConnection, token: str, now: datetime
) -> lane_repo.AfterCommit[sessions.Completion] | None:
    """Complete a session whose trials are all answered, or None (nothing to keep); the
    completion holds once the commit has confirmed that the session was still in progress."""
    if len(token) not in sessions.TOKEN_LENGTHS:
        return None
    token_hash = hash_token(token)
    found = lane_repo.complete_session(connection, token_hash, now)
    if found is None:
        return None
    context, marked = found
    _forget_session(token_hash)  # no more answers (if the commit fails, a miss reads it again)
    return lane_repo.AfterCommit(_completion(context), marked)


def try_complete_many(
    connection: lane_repo.LaneConnection, tokens: list[str], now: datetime
) -> list[sessions.Completion | None]:
    """PostgreSQL: ``try_complete`` for each of ``tokens``, each of a different session, in one
    statement: per token its completion where its session was marked, None (hand it on)
    where not. Nothing is left to confirm: the statement is its own transaction."""
    completions: list[sessions.Completion | None] = [None] * len(tokens)
    asked = [(index, hash_token(token)) for index, token in enumerate(tokens)
             if len(token) in sessions.TOKEN_LENGTHS]
    if not asked:
        return completions
    found = lane_repo.complete_sessions(connection, [token_hash for _, token_hash in asked], now)
    for (index, token_hash), each in zip(asked, found, strict=True):
        if each is None:
            continue
        context, marked = each
        _forget_session(token_hash)
        if marked:
            completions[index] = _completion(context)
    return completions


def _completion(context: lane_repo.CompletionContext) -> sessions.Completion:
    details: dict[str, Any] = {
        "platform": context.platform,
        "assignment_id": context.assignment_id,
        "turk_submit_to": context.turk_submit_to,
    }
    return sessions.completion_for(
        context.completion_code, context.prolific_completion_url, **details
    )
