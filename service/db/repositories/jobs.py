"""Job rows: create, claim atomically, beat, finish, and find the stale ones.

Every state change is one conditional UPDATE, so two workers (or a worker and the reaper) racing
on the same job cannot both win: the row count says who did. Callers own the transaction.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import and_, or_, select, update
from sqlalchemy.orm import Session

from service.db.base import utcnow
from service.db.models.ml import Job, JobStatus
from service.errors import NotFound

__all__ = [
    "claim_job",
    "create_job",
    "fail_job",
    "finish_job",
    "get_job",
    "record_progress",
    "requeue_stale_job",
    "stale_running_job_ids",
]


def create_job(
    session: Session,
    *,
    kind: str,
    params: dict[str, Any],
    max_attempts: int = 3,
    requested_by_id: int | None = None,
) -> Job:
    """Insert a queued job and flush it (its id is then known)."""
    if max_attempts < 1:
        raise ValueError(f"max_attempts is {max_attempts}; expected at least 1")
    job = Job(
        kind=kind,
        params=params,
        status=JobStatus.QUEUED.value,
        progress=0.0,
        message="queued",
        attempts=0,
        max_attempts=max_attempts,
        requested_by_id=requested_by_id,
    )
    session.add(job)
    session.flush()
    return job


def get_job(session: Session, job_id: int) -> Job:
    job = session.get(Job, job_id, populate_existing=True)
    if job is None:
        raise NotFound(f"job {job_id} does not exist")
    return job


def claim_job(session: Session, job_id: int, *, stale_before: datetime) -> bool:
    """Mark the job running for this worker if it is queued, or running with a stale heartbeat.

    Returns False when another worker holds it (fresh heartbeat), it has finished, or its
    attempts are used up; the caller then does nothing (a re-delivered task is harmless).
    """
    now = utcnow()
    claimable = or_(
        Job.status == JobStatus.QUEUED.value,
        and_(
            Job.status == JobStatus.RUNNING.value,
            or_(Job.heartbeat_at.is_(None), Job.heartbeat_at < stale_before),
        ),
    )
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, claimable, Job.attempts < Job.max_attempts)
        .values(
            status=JobStatus.RUNNING.value,
            attempts=Job.attempts + 1,
            started_at=now,
            heartbeat_at=now,
            finished_at=None,
            error=None,
            message="started",
        )
        .execution_options(synchronize_session=False)
    )
    return _rowcount(result) == 1


def record_progress(
    session: Session,
    job_id: int,
    *,
    progress: float | None = None,
    message: str | None = None,
) -> bool:
    """Beat the heartbeat of a running job, optionally with progress (0..1) and a message.

    Returns False if the job is no longer running (it was reaped or finished elsewhere).
    """
    values: dict[str, Any] = {"heartbeat_at": utcnow()}
    if progress is not None:
        if not 0.0 <= progress <= 1.0:
            raise ValueError(f"progress is {progress!r}; expected a number in [0, 1]")
        values["progress"] = float(progress)
    if message is not None:
        values["message"] = message
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status == JobStatus.RUNNING.value)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    return _rowcount(result) == 1


def finish_job(session: Session, job_id: int, *, result: dict[str, Any], message: str) -> None:
    session.execute(
        update(Job)
        .where(Job.id == job_id)
        .values(
            status=JobStatus.SUCCEEDED.value,
            progress=1.0,
            result=result,
            message=message,
            finished_at=utcnow(),
            heartbeat_at=utcnow(),
        )
        .execution_options(synchronize_session=False)
    )


def fail_job(session: Session, job_id: int, *, error: str) -> None:
    session.execute(
        update(Job)
        .where(Job.id == job_id)
        .values(
            status=JobStatus.FAILED.value,
            error=error,
            message=f"failed: {error}",
            finished_at=utcnow(),
        )
        .execution_options(synchronize_session=False)
    )


def stale_running_job_ids(session: Session, *, stale_before: datetime) -> list[int]:
    """Running jobs whose last heartbeat is older than ``stale_before`` (their worker died)."""
    rows = session.scalars(
        select(Job.id)
        .where(
            Job.status == JobStatus.RUNNING.value,
            or_(Job.heartbeat_at.is_(None), Job.heartbeat_at < stale_before),
        )
        .order_by(Job.id)
    )
    return list(rows)


def requeue_stale_job(session: Session, job_id: int, *, stale_before: datetime) -> str:
    """Put a stale running job back in the queue, or fail it when its attempts are used up.

    Returns ``"requeued"``, ``"failed"`` or ``"skipped"`` (it beat again or finished meanwhile).
    """
    stale = and_(
        Job.id == job_id,
        Job.status == JobStatus.RUNNING.value,
        or_(Job.heartbeat_at.is_(None), Job.heartbeat_at < stale_before),
    )
    requeued = session.execute(
        update(Job)
        .where(stale, Job.attempts < Job.max_attempts)
        .values(
            status=JobStatus.QUEUED.value,
            message=f"re-queued: its worker stopped beating before {stale_before.isoformat()}",
        )
        .execution_options(synchronize_session=False)
    )
    if _rowcount(requeued) == 1:
        return "requeued"
    failed = session.execute(
        update(Job)
        .where(stale, Job.attempts >= Job.max_attempts)
        .values(
            status=JobStatus.FAILED.value,
            error="its worker stopped responding on every attempt",
            message="failed: its worker stopped responding on every attempt",
            finished_at=utcnow(),
        )
        .execution_options(synchronize_session=False)
    )
    return "failed" if _rowcount(failed) == 1 else "skipped"


def _rowcount(result: Any) -> int:
    return int(getattr(result, "rowcount", 0))
