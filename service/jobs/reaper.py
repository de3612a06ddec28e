"""The reaper: running jobs whose heartbeat went stale lost their worker; queue them again.

huey loses a task whose worker is killed mid-run (kill -9, out of memory). The job row keeps
beating while a worker is alive, so a stale heartbeat means a dead worker: the reaper puts the
job back to ``queued`` and enqueues it again (or fails it when its attempts are used up). The
task is keyed by the job id and the claim is conditional, so a false alarm costs nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta

from sqlalchemy.orm import Session, sessionmaker

from service.db.base import utcnow
from service.db.engine import session_scope
from service.db.repositories import jobs as job_rows
from service.jobs.runner import DEFAULT_STALE_AFTER_S

__all__ = ["ReapReport", "reap_stale_jobs"]


@dataclass(frozen=True)
class ReapReport:
    requeued: list[int] = field(default_factory=list)
    failed: list[int] = field(default_factory=list)


def reap_stale_jobs(
    factory: sessionmaker[Session],
    enqueue: Callable[[int], None],
    *,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
    now: datetime | None = None,
) -> ReapReport:
    """Re-queue (and enqueue) every running job whose heartbeat is older than ``stale_after_s``."""
    stale_before = (now or utcnow()) - timedelta(seconds=stale_after_s)
    report = ReapReport()
    with session_scope(factory, write=False) as session:
        candidates = job_rows.stale_running_job_ids(session, stale_before=stale_before)
    for job_id in candidates:
        with session_scope(factory) as session:
            outcome = job_rows.requeue_stale_job(session, job_id, stale_before=stale_before)
        if outcome == "requeued":
            enqueue(job_id)  # after the commit, so the worker finds the row queued
            report.requeued.append(job_id)
        elif outcome == "failed":
            report.failed.append(job_id)
    return report
