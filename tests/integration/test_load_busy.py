"""A saturated database answers 503 with Retry-After, stores nothing, and a retry succeeds."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

import service.db.engine as engine_module
from service.db.engine import WriteLockTimeout, session_scope
from service.db.models.study import Participant
from service.web.deps import engine_pool_options, is_saturation


@pytest.mark.only_database("sqlite")
def test_a_request_waiting_past_the_write_lock_gets_503_and_nothing_is_stored(
    client: Any, study_factory: Callable[..., str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # The process-wide write lock exists on SQLite only.
    factory = client.app.state.sessionmaker
    slug = study_factory(factory, "busy", datasets=(("A", 6, 3),))
    monkeypatch.setattr(engine_module, "WRITE_LOCK_WAIT_S", 0.2)
    holding, release = threading.Event(), threading.Event()

    def hold_the_write_lock() -> None:
        with session_scope(factory):
            holding.set()
            release.wait(30)

    holder = threading.Thread(target=hold_the_write_lock)
    holder.start()
    try:
        assert holding.wait(10)
        busy = client.post(f"/api/v1/studies/{slug}/sessions",
                           json={"platform": "prolific", "worker_id": "B1"})
    finally:
        release.set()
        holder.join(30)
    assert busy.status_code == 503, busy.text
    assert busy.headers["retry-after"] == "1"
    assert "nothing was stored" in busy.json()["detail"]
    with factory() as db:
        assert db.scalar(select(func.count(Participant.id))
                         .where(Participant.worker_id == "B1")) == 0
    again = client.post(f"/api/v1/studies/{slug}/sessions",
                        json={"platform": "prolific", "worker_id": "B1"})
    assert again.status_code == 201, again.text


def test_which_errors_count_as_saturation() -> None:
    assert is_saturation(PoolTimeout("QueuePool limit of size 16 overflow 4 reached"))
    assert is_saturation(WriteLockTimeout("write lock"))
    locked = OperationalError("INSERT ...", {}, Exception("database is locked"))
    assert is_saturation(locked)
    other = OperationalError("SELECT ...", {}, Exception("no such table: answer"))
    assert not is_saturation(other)
    assert not is_saturation(ValueError("database is locked"))  # not a database error


def test_the_pool_holds_every_capped_session_and_waits_as_long_as_the_write_lock() -> None:
    from service.web.deps import MAX_CONCURRENT_SESSIONS

    options = engine_pool_options()
    assert options["pool_size"] >= MAX_CONCURRENT_SESSIONS
    assert options["pool_timeout"] == engine_module.WRITE_LOCK_WAIT_S
