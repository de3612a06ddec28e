"""A worker killed with SIGKILL mid-job: the reaper re-queues its job and another worker runs it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.db.engine import session_scope
from service.db.repositories import jobs as job_rows
from service.jobs.queue import make_huey
from service.jobs.system import JobSystem

REPO_ROOT = Path(__file__).resolve().parents[2]

WORKER = """
import os, sys, time
sys.path.insert(0, {root!r})
from service.config import Settings
from service.db.engine import make_engine, make_sessionmaker
from service.jobs.queue import make_huey
from service.jobs.system import JobSystem

def slow(factory, job_id, params, progress):
    for step in range(params["steps"]):
        progress(step / params["steps"], f"step {{step}}")
        time.sleep(0.05)
    return {{"pid": os.getpid()}}

settings = Settings(database_url={url!r}, data_dir={data!r}, queue_backend="sqlite")
system = JobSystem(make_huey(settings, name="crash-test"),
                   make_sessionmaker(make_engine({url!r})),
                   handlers={{"slow": slow}}, heartbeat_s=0.2, stale_after_s=1.0)
system.huey.create_consumer(workers=1, periodic=False, initial_delay=0.05, max_delay=0.2).run()
"""


def _slow(*_args: Any) -> dict[str, Any]:  # the test side only submits; workers run the job
    raise AssertionError("the test process must not run the job")


def _start_worker(script: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, str(script)],
        cwd=REPO_ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _wait(factory: sessionmaker[Session], job_id: int, done: Any, seconds: float = 60) -> Any:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        with session_scope(factory, write=False) as session:
            job = job_rows.get_job(session, job_id)
        if done(job):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not get there: {job.status} {job.message}")


@pytest.mark.slow
def test_sigkilled_worker_job_is_retried_by_another(
    migrated_url: str, factory: sessionmaker[Session], tmp_path: Path
) -> None:
    script = tmp_path / "worker.py"
    script.write_text(WORKER.format(root=str(REPO_ROOT), url=migrated_url, data=str(tmp_path)))
    settings = Settings(database_url=migrated_url, data_dir=tmp_path, queue_backend="sqlite")
    system = JobSystem(
        make_huey(settings, name="crash-test"),
        factory,
        handlers={"slow": _slow},
        stale_after_s=1.0,
    )
    first = _start_worker(script)
    second: subprocess.Popen[bytes] | None = None
    try:
        job_id = system.submit("slow", {"steps": 60})
        running = _wait(factory, job_id, lambda j: j.status == "running" and j.progress > 0.1)
        assert running.attempts == 1
        os.kill(first.pid, signal.SIGKILL)  # no cleanup of any kind: the job row stays "running"
        first.wait(10)
        time.sleep(1.5)  # its heartbeat goes stale
        report = system.reap()
        # (the database is shared with other tests: count only this test's job)
        assert job_id in report.requeued
        second = _start_worker(script)
        done = _wait(factory, job_id, lambda j: j.status in ("succeeded", "failed"))
        assert (done.status, done.attempts) == ("succeeded", 2)
        assert done.result == {"pid": second.pid}
    finally:
        for process in (first, second):
            if process is not None and process.poll() is None:
                process.terminate()
                process.wait(10)
        system.huey.storage.close()
