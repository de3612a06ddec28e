"""The participant lane's group commit on SQLite (``service.web.participant_lane``).

The writing units of work of one turn of the event loop share one transaction, each in its own
savepoint, and one commit (one sync to disk with ``synchronous=FULL``). These tests run the
lane's real ``LaneDatabase.run`` concurrently on a real migrated SQLite file and read back what
was stored: a batch commits together, a failing unit is rolled back alone, a failed commit keeps
nothing and hands every unit on, the process' write lock is never waited for on the loop, and
the loop goes on while a batch commits in the commit thread, the writes that arrive meanwhile
waiting for it and sharing the next batch.
(PostgreSQL's lane commits each unit in its own transaction: tests/test_participant_lane.py.)
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from service.config import Settings
from service.db.engine import sqlite_write_lock
from service.db.migrate import migrate
from service.db.models.study import Answer, Participant
from service.db.repositories import lane as lane_repo
from service.studies import sessions
from service.studies.tokens import hash_token
from service.web.app import create_app
from service.web.participant_lane import LaneDatabase

RATINGS = {"submissive": 2, "withdrawn": 1, "dominant": 4, "confident": 5}


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    url = f"sqlite:///{tmp_path / 'group.db'}"
    migrate(url)
    settings = Settings(database_url=url, embedded_worker=False, data_dir=tmp_path,
                        warm_stimuli=False)
    with TestClient(create_app(settings)) as test_client:
        yield test_client


@pytest.fixture
def participant(client: TestClient, study_factory: Callable[..., str]) -> dict[str, Any]:
    """A signed-up participant: its id and its rating trials (at least 4)."""
    state = client.app.state  # type: ignore[attr-defined]
    slug = study_factory(state.sessionmaker, "group", datasets=(("A", 8, 6),))
    token = client.post(f"/api/v1/studies/{slug}/sessions", json={
        "platform": "prolific", "worker_id": "GROUP", "prolific_session_id": "GROUP-s",
    }).json()["token"]
    trials = [t for t in client.get(f"/api/v1/sessions/{token}").json()["trials"]
              if t["kind"] == "rating"]
    with state.sessionmaker() as db:
        participant_id = db.scalars(
            select(Participant.id).where(Participant.worker_id == "GROUP")).one()
    assert len(trials) >= 4
    return {"id": participant_id, "token_hash": hash_token(token), "trials": trials}


@pytest.fixture
def database(client: TestClient) -> Iterator[LaneDatabase]:
    lane = LaneDatabase(client.app.state.engine)  # type: ignore[attr-defined]
    try:
        yield lane
    finally:
        asyncio.run(lane.aclose())


def _store(participant: dict[str, Any], trial: dict[str, Any], watched_ms: int) -> Any:
    """The lane's answer unit of work for ``trial``, whose result is ``watched_ms``."""
    answer_in = sessions.AnswerIn(ratings=dict(RATINGS), watched_ms=watched_ms)
    values = sessions.answer_values(trial["id"], trial["kind"], None, participant["id"],
                                    dict(RATINGS), answer_in, datetime.now(UTC))

    def work(connection: Any) -> Any:
        stored = lane_repo.store_new_answer(connection, participant["token_hash"], values)
        return None if stored is None else watched_ms

    return work


def _together(database: LaneDatabase, works: list[Any]) -> list[Any]:
    """Run ``works`` as concurrent requests would: started in the same turn of the loop."""
    async def scenario() -> list[Any]:
        return list(await asyncio.gather(*(database.run(w, write=True) for w in works)))

    return asyncio.run(scenario())


def _stored(client: TestClient, participant: dict[str, Any]) -> dict[int, int]:
    with client.app.state.sessionmaker() as db:  # type: ignore[attr-defined]
        rows = db.execute(select(Answer.trial_id, Answer.watched_ms)
                          .where(Answer.participant_id == participant["id"])).all()
    return {int(trial_id): int(watched) for trial_id, watched in rows}


def test_the_writes_of_one_loop_turn_share_one_commit(
    client: TestClient, participant: dict[str, Any], database: LaneDatabase
) -> None:
    trials = participant["trials"][:4]
    results = _together(database, [_store(participant, t, 1000 + i)
                                   for i, t in enumerate(trials)])
    assert results == [1000, 1001, 1002, 1003]
    assert (database.batches_committed, database.units_committed) == (1, 4)
    assert _stored(client, participant) == {t["id"]: 1000 + i for i, t in enumerate(trials)}
    # A unit on its own is a batch of one.
    assert _together(database, [_store(participant, participant["trials"][4], 7)]) == [7]
    assert (database.batches_committed, database.units_committed) == (2, 5)


def test_a_failing_unit_is_rolled_back_alone(
    client: TestClient, participant: dict[str, Any], database: LaneDatabase
) -> None:
    first, second, third = participant["trials"][:3]
    insert_second = _store(participant, second, 2)

    def insert_then_fail(connection: Any) -> Any:
        insert_second(connection)  # written, then the unit fails: its savepoint is undone
        raise RuntimeError("a bug after the insert")

    results = _together(database, [_store(participant, first, 1), insert_then_fail,
                                   _store(participant, third, 3)])
    assert results == [1, None, 3]
    assert _stored(client, participant) == {first["id"]: 1, third["id"]: 3}
    assert (database.batches_committed, database.units_committed) == (1, 2)
    # The same trial's answer stored again in one batch: the second is not confirmed.
    assert _together(database, [_store(participant, second, 20),
                                _store(participant, second, 21)]) == [20, None]
    assert _stored(client, participant)[second["id"]] == 20


def test_a_failed_commit_keeps_nothing_and_hands_every_unit_on(
    client: TestClient, participant: dict[str, Any], database: LaneDatabase
) -> None:
    first = participant["trials"][0]

    def violate_at_commit(connection: Any) -> Any:
        raw = connection.connection.dbapi_connection
        # A deferred foreign key is checked at COMMIT: the whole batch's commit fails, as a
        # full disk or an I/O error would make it fail.
        raw.execute("PRAGMA defer_foreign_keys = ON")
        raw.execute("INSERT INTO session_token (participant_id, token_hash, created_at) "
                    "VALUES (2147483000, 'no-such-participant', '2026-12-12 00:00:00')")
        return "written"

    assert _together(database, [_store(participant, first, 1), violate_at_commit]) == [None,
                                                                                         None]
    assert _stored(client, participant) == {}
    assert database.batches_committed == 0
    lock = sqlite_write_lock(client.app.state.engine)  # type: ignore[attr-defined]
    assert lock.acquire(blocking=False)  # released after the failed commit
    lock.release()
    # The next batch starts clean on a usable connection.
    assert _together(database, [_store(participant, first, 5)]) == [5]
    assert _stored(client, participant) == {first["id"]: 5}


def test_a_write_while_the_lock_is_taken_is_handed_on_not_waited_for(
    client: TestClient, participant: dict[str, Any], database: LaneDatabase
) -> None:
    lock = sqlite_write_lock(client.app.state.engine)  # type: ignore[attr-defined]
    first = participant["trials"][0]
    assert lock.acquire(blocking=False)  # as a reference-path writer in a thread holds it
    try:
        assert _together(database, [_store(participant, first, 1)]) == [None]
    finally:
        lock.release()
    assert _stored(client, participant) == {}
    assert _together(database, [_store(participant, first, 2)]) == [2]


def test_the_loop_goes_on_while_a_batch_commits_and_later_writes_wait_for_it(
    client: TestClient, participant: dict[str, Any], database: LaneDatabase
) -> None:
    # The commit runs in the lane's commit thread. Here that thread is kept busy until the
    # test lets it go, so the first batch's commit is still to come while the loop runs on.
    first, *later = participant["trials"][:4]
    gate = threading.Event()
    database._committer = ThreadPoolExecutor(1)
    database._committer.submit(gate.wait, 30)

    def count_answers(connection: Any) -> int:
        return int(connection.exec_driver_sql("SELECT count(*) FROM answer").scalar())

    async def scenario() -> tuple[list[Any], list[Any], int | None, bool]:
        committing = asyncio.ensure_future(database.run(_store(participant, first, 1),
                                                        write=True))
        while database._committing is None:  # the batch's commit has started
            await asyncio.sleep(0)
        # A read on the loop is answered at once, and sees none of the batch yet.
        seen = await database.run(count_answers, write=False)
        waiting = [asyncio.ensure_future(database.run(_store(participant, t, 10 + i),
                                                      write=True))
                   for i, t in enumerate(later)]
        await asyncio.sleep(0.05)
        still_waiting = not any(w.done() for w in waiting) and not committing.done()
        gate.set()
        return [await committing], list(await asyncio.gather(*waiting)), seen, still_waiting

    first_result, later_results, seen, still_waiting = asyncio.run(scenario())
    assert first_result == [1]
    assert later_results == [10, 11, 12]  # waited for the commit, not handed on
    assert seen == 0 and still_waiting
    # The writes that arrived during the commit shared the next batch.
    assert (database.batches_committed, database.units_committed) == (2, 4)
    assert _stored(client, participant) == {
        first["id"]: 1, **{t["id"]: 10 + i for i, t in enumerate(later)}}


def test_closing_commits_a_batch_that_is_due_and_its_turn_then_finds_it_done(
    client: TestClient, participant: dict[str, Any], database: LaneDatabase
) -> None:
    first = participant["trials"][0]

    errors: list[dict[str, Any]] = []  # what the loop's callbacks raised

    async def scenario() -> Any:
        asyncio.get_running_loop().set_exception_handler(lambda _, context: errors.append(context))
        unit = asyncio.ensure_future(database.run(_store(participant, first, 9), write=True))
        await asyncio.sleep(0)  # the unit has run; its batch's commit is due at the next turn
        assert database._batch is not None
        await database.aclose()  # commits it now, and waits for the commit
        result = await unit
        await asyncio.sleep(0.05)  # the commit's own turn comes, and finds it done
        return result

    assert asyncio.run(scenario()) == 9
    assert errors == []
    assert (database.batches_committed, database.units_committed) == (1, 1)
    assert _stored(client, participant) == {first["id"]: 9}
    lock = sqlite_write_lock(client.app.state.engine)  # type: ignore[attr-defined]
    assert lock.acquire(blocking=False)  # released once, and free
    lock.release()
