"""Job rows and the huey job system: claims, progress, failures, the reaper, a consumer."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator, Mapping
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from huey import MemoryHuey
from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.db.base import utcnow
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.ml import Job
from service.db.repositories import jobs as job_rows
from service.jobs.queue import make_huey, postgres_dsn
from service.jobs.runner import ProgressFn
from service.jobs.system import EmbeddedConsumer, JobSystem


@pytest.fixture
def factory(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    # A real engine (not the rollback fixture): the runner's heartbeat thread needs its own
    # connections, and the rows committed here are counted by id only.
    engine = make_engine(migrated_url)
    yield make_sessionmaker(engine)
    engine.dispose()


class Recorder:
    """A job handler that records its calls and reports progress."""

    def __init__(self, fail_with: Exception | None = None, hold: threading.Event | None = None):
        self.calls: list[dict[str, Any]] = []
        self.fail_with = fail_with
        self.hold = hold

    def __call__(
        self,
        _factory: sessionmaker[Session],
        _job_id: int,
        params: Mapping[str, Any],
        progress: ProgressFn,
    ) -> dict[str, Any]:
        self.calls.append(dict(params))
        progress(0.5, "half way")
        if self.hold is not None:
            self.hold.wait(10)
        if self.fail_with is not None:
            raise self.fail_with
        return {"echo": params["value"]}


def _system(factory: sessionmaker[Session], handler: Recorder, **kwargs: Any) -> JobSystem:
    return JobSystem(
        MemoryHuey("test", results=False), factory, handlers={"echo": handler}, **kwargs
    )


def _job(factory: sessionmaker[Session], job_id: int) -> Job:
    with session_scope(factory, write=False) as session:
        return job_rows.get_job(session, job_id)


def test_submitted_job_runs_once_and_records_its_result(factory: sessionmaker[Session]) -> None:
    handler = Recorder()
    system = _system(factory, handler)
    job_id = system.submit("echo", {"value": 7}, enqueue=False)
    queued = _job(factory, job_id)
    assert (queued.status, queued.progress, queued.attempts) == ("queued", 0.0, 0)

    assert system.run_now(job_id) == "succeeded"
    done = _job(factory, job_id)
    assert (done.status, done.progress, done.result, done.attempts) == (
        "succeeded",
        1.0,
        {"echo": 7},
        1,
    )
    assert done.finished_at is not None and done.heartbeat_at is not None
    # A second delivery of the same task is harmless: nothing runs again.
    assert system.run_now(job_id) == "not-claimed"
    assert handler.calls == [{"value": 7}]


def test_unknown_kind_is_refused_at_submission(factory: sessionmaker[Session]) -> None:
    with pytest.raises(ValueError, match=r"job kind 'nope' is unknown; known: \['echo'\]"):
        _system(factory, Recorder()).submit("nope", {})


def test_expected_error_fails_the_job_with_its_message(factory: sessionmaker[Session]) -> None:
    system = _system(factory, Recorder(fail_with=ValueError("study 'x' has no ratings")))
    job_id = system.submit("echo", {"value": 1}, enqueue=False)
    assert system.run_now(job_id) == "failed"
    job = _job(factory, job_id)
    assert job.status == "failed"
    assert job.error == "study 'x' has no ratings"
    assert job.progress == 0.5  # what it had reached


def test_crash_fails_the_job_naming_the_exception(factory: sessionmaker[Session]) -> None:
    system = _system(factory, Recorder(fail_with=ZeroDivisionError("boom")))
    job_id = system.submit("echo", {"value": 1}, enqueue=False)
    assert system.run_now(job_id) == "failed"
    assert _job(factory, job_id).error == "ZeroDivisionError: boom"


def test_running_job_with_fresh_heartbeat_is_not_claimed_twice(
    factory: sessionmaker[Session],
) -> None:
    hold = threading.Event()
    handler = Recorder(hold=hold)
    system = _system(factory, handler, heartbeat_s=0.05)
    job_id = system.submit("echo", {"value": 3}, enqueue=False)
    outcomes: list[str] = []
    worker = threading.Thread(target=lambda: outcomes.append(system.run_now(job_id)))
    worker.start()
    deadline = time.monotonic() + 10
    while _job(factory, job_id).message != "half way" and time.monotonic() < deadline:
        time.sleep(0.02)
    first_beat = _job(factory, job_id).heartbeat_at
    time.sleep(0.2)
    assert _job(factory, job_id).heartbeat_at > first_beat  # the heartbeat thread beats
    assert system.run_now(job_id) == "not-claimed"  # a second worker backs off
    hold.set()
    worker.join()
    assert outcomes == ["succeeded"]
    assert len(handler.calls) == 1


def _make_stale(factory: sessionmaker[Session], job_id: int, *, attempts: int) -> None:
    with session_scope(factory) as session:
        session.execute(
            update(Job)
            .where(Job.id == job_id)
            .values(
                status="running",
                attempts=attempts,
                heartbeat_at=utcnow() - timedelta(minutes=10),
                started_at=utcnow() - timedelta(minutes=11),
            )
        )


def test_reaper_requeues_a_crashed_workers_job_and_it_then_runs(
    factory: sessionmaker[Session],
) -> None:
    handler = Recorder()
    system = _system(factory, handler, stale_after_s=60)
    job_id = system.submit("echo", {"value": 5}, enqueue=False)
    _make_stale(factory, job_id, attempts=1)  # a worker claimed it, then died (kill -9)
    fresh_id = system.submit("echo", {"value": 6}, enqueue=False)
    with session_scope(factory) as session:  # a live worker's job: beating now
        job_rows.claim_job(session, fresh_id, stale_before=utcnow() - timedelta(minutes=1))

    report = system.reap()
    assert job_id in report.requeued
    assert fresh_id not in report.requeued and fresh_id not in report.failed
    requeued = _job(factory, job_id)
    assert requeued.status == "queued"
    assert requeued.message.startswith("re-queued: its worker stopped beating")
    assert system.huey.pending_count() == len(report.requeued)

    # The consumer side: huey delivers the task, which claims and runs the job.
    task = system.huey.dequeue()
    assert task is not None
    system.huey.execute(task)
    done = _job(factory, job_id)
    assert (done.status, done.attempts, done.result) == ("succeeded", 2, {"echo": 5})
    assert _job(factory, fresh_id).status == "running"
    with session_scope(factory) as session:  # leave no running job behind for other tests
        job_rows.fail_job(session, fresh_id, error="test over")


def test_reaper_fails_a_job_whose_attempts_are_used_up(factory: sessionmaker[Session]) -> None:
    system = _system(factory, Recorder())
    job_id = system.submit("echo", {"value": 1}, enqueue=False, max_attempts=2)
    _make_stale(factory, job_id, attempts=2)
    report = system.reap()
    assert job_id in report.failed
    job = _job(factory, job_id)
    assert job.status == "failed"
    assert job.error == "its worker stopped responding on every attempt"
    # and a stale job with no attempts left cannot be claimed either
    assert system.run_now(job_id) == "not-claimed"


def test_progress_outside_unit_range_is_refused(factory: sessionmaker[Session]) -> None:
    expected = r"progress is 1.5; expected a number in \[0, 1\]"
    with session_scope(factory) as session, pytest.raises(ValueError, match=expected):
        job_rows.record_progress(session, 1, progress=1.5)


def test_embedded_consumer_runs_enqueued_jobs(
    factory: sessionmaker[Session], tmp_path: Path
) -> None:
    huey = make_huey(Settings(database_url="sqlite://", queue_backend="sqlite", data_dir=tmp_path))
    assert (tmp_path / "demeanor-queue.db").is_file()
    handler = Recorder()
    system = JobSystem(huey, factory, handlers={"echo": handler})
    consumer = EmbeddedConsumer(system)
    consumer.start()
    try:
        job_id = system.submit("echo", {"value": 11})
        deadline = time.monotonic() + 15
        while _job(factory, job_id).status != "succeeded" and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        consumer.stop()
    assert _job(factory, job_id).result == {"echo": 11}


def test_queue_backends_and_their_errors(tmp_path: Path) -> None:
    assert postgres_dsn("postgresql+psycopg://u:p@127.0.0.1:5432/db") == (
        "postgresql://u:p@127.0.0.1:5432/db"
    )
    with pytest.raises(ValueError, match="needs a PostgreSQL database_url; received 'sqlite'"):
        postgres_dsn("sqlite:///x.db")
    with pytest.raises(ValueError, match=r"queue_backend is 'kafka'; allowed: \['sqlite'"):
        make_huey(Settings(queue_backend="kafka", data_dir=tmp_path))
    assert type(make_huey(Settings(queue_backend="memory", data_dir=tmp_path))).__name__ == (
        "MemoryHuey"
    )


def test_shared_queue_backends_deliver_jobs(
    database_kind: str, migrated_url: str, factory: sessionmaker[Session], tmp_path: Path
) -> None:
    """The scale-out backends: a job enqueued on Redis (and, with a PostgreSQL application
    database, on PostgreSQL) is delivered and run."""
    import secrets

    backends = ["redis", "postgres"] if database_kind == "postgres" else ["redis"]
    for backend in backends:
        settings = Settings(database_url=migrated_url, queue_backend=backend, data_dir=tmp_path)
        huey = make_huey(settings, name=f"test-{secrets.token_hex(4)}")
        try:
            huey.flush()
            system = JobSystem(huey, factory, handlers={"echo": Recorder()})
            job_id = system.submit("echo", {"value": 21})
            task = huey.dequeue()
            assert task is not None, backend
            huey.execute(task)
            assert _job(factory, job_id).result == {"echo": 21}, backend
            assert huey.dequeue() is None
        finally:
            huey.flush()
            huey.storage.close()
