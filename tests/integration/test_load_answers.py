"""The lean answer path under races: concurrent duplicates through ON CONFLICT DO NOTHING.

Real commits on SQLite and PostgreSQL (threads, one unit of work each): the same answer sent
at once by several tabs is stored once (one 201, the rest 200); different answers sent at once
store exactly one of them, and every other is a conflict naming the stored one.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from sqlalchemy import select

from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.study import Answer
from service.errors import Conflict
from service.studies.sessions import AnswerIn, SignUp, start_session, submit_answer

N = 8


def _race(factory: Any, token: str, trial_id: int, ratings_for: Callable[[int], dict]) -> list:
    barrier = threading.Barrier(N)
    results: list[Any] = [None] * N

    def go(i: int) -> None:
        barrier.wait()
        try:
            with session_scope(factory) as session:
                results[i] = submit_answer(
                    session, token, trial_id, AnswerIn(ratings=ratings_for(i), watched_ms=10)
                )
        except Conflict as exc:
            results[i] = exc

    threads = [threading.Thread(target=go, args=(i,)) for i in range(N)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    return results


def test_concurrent_identical_and_conflicting_answers_store_exactly_one(
    migrated_url: str, study_factory: Callable[..., str]
) -> None:
    engine = make_engine(migrated_url)
    factory = make_sessionmaker(engine)
    try:
        slug = study_factory(factory, "race", datasets=(("A", 6, 3),), n_frames=20)
        with session_scope(factory) as session:
            view = start_session(session, slug, SignUp(platform="prolific", worker_id="R1"))
        names = [str(item["name"]) for item in view.trials[0].items]
        first, second = view.trials[0].id, view.trials[1].id

        same = _race(factory, view.token or "", first, lambda _i: dict.fromkeys(names, 3))
        assert sorted(r.created for r in same) == [False] * (N - 1) + [True]
        assert all(r.answered == 1 and r.total == len(view.trials) for r in same)

        different = _race(factory, view.token or "", second,
                          lambda i: dict.fromkeys(names, 1 + i % 5))
        won = [r for r in different if not isinstance(r, Conflict)]
        lost = [r for r in different if isinstance(r, Conflict)]
        with session_scope(factory, write=False) as session:
            stored = session.execute(
                select(Answer.trial_id, Answer.ratings).where(Answer.trial_id.in_([first, second]))
            ).all()
        assert len(stored) == 2
        kept = next(dict(r) for t, r in stored if t == second)
        # The winner is acknowledged; others with the same ratings are 200s, the rest 409s.
        assert sum(r.created for r in won) == 1
        assert all(dict.fromkeys(names, 1 + i % 5) == kept
                   for i, r in enumerate(different) if not isinstance(r, Conflict))
        assert all("never overwritten" in str(exc) for exc in lost)
        assert len(lost) == sum(1 for i in range(N) if dict.fromkeys(names, 1 + i % 5) != kept)
        assert all(r.answered == 2 for r in won)
    finally:
        engine.dispose()
