"""The job system: job rows in the application database, delivered by huey, run by a consumer.

``JobSystem`` registers two tasks on its huey instance: ``demeanor.run_job(job_id)`` (claim and
run one job row) and a once-a-minute ``demeanor.reap_stale_jobs``. ``submit`` writes the job row
and commits before enqueueing, so a worker never receives the id of a row it cannot see.

Deployment: the single-machine default runs a consumer thread inside the app process
(``EmbeddedConsumer``, with huey's signal handlers switched off so uvicorn keeps its own); with
several replicas run ``python -m service.jobs.worker`` processes against a shared backend.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from huey import Huey, crontab
from huey.consumer import Consumer
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.db.engine import session_scope
from service.db.repositories import jobs as job_rows
from service.jobs.handlers import default_handlers
from service.jobs.queue import make_huey
from service.jobs.reaper import ReapReport, reap_stale_jobs
from service.jobs.runner import (
    DEFAULT_HEARTBEAT_S,
    DEFAULT_STALE_AFTER_S,
    JobHandler,
    Outcome,
    execute_job,
)

__all__ = ["EmbeddedConsumer", "JobSystem", "job_system_from_settings"]

logger = logging.getLogger(__name__)


class JobSystem:
    """Job rows plus the huey queue that delivers them."""

    def __init__(
        self,
        huey: Huey,
        factory: sessionmaker[Session],
        *,
        handlers: Mapping[str, JobHandler] | None = None,
        heartbeat_s: float = DEFAULT_HEARTBEAT_S,
        stale_after_s: float = DEFAULT_STALE_AFTER_S,
    ) -> None:
        self.huey = huey
        self.factory = factory
        self.handlers = dict(default_handlers() if handlers is None else handlers)
        self.heartbeat_s = heartbeat_s
        self.stale_after_s = stale_after_s
        self._run_task = huey.task(name="demeanor.run_job")(self.run_now)
        huey.periodic_task(crontab(minute="*"), name="demeanor.reap_stale_jobs")(self.reap)

    def submit(
        self,
        kind: str,
        params: dict[str, Any],
        *,
        requested_by_id: int | None = None,
        max_attempts: int = 3,
        enqueue: bool = True,
    ) -> int:
        """Create a queued job row (committed) and, unless told not to, enqueue it."""
        if kind not in self.handlers:
            raise ValueError(f"job kind {kind!r} is unknown; known: {sorted(self.handlers)}")
        with session_scope(self.factory) as session:
            job_id = job_rows.create_job(
                session,
                kind=kind,
                params=params,
                max_attempts=max_attempts,
                requested_by_id=requested_by_id,
            ).id
        if enqueue:
            self.enqueue(job_id)
        return job_id

    def enqueue(self, job_id: int) -> None:
        """Ask a worker to run job ``job_id`` (harmless if it has run or is running)."""
        self._run_task(job_id)

    def run_now(self, job_id: int) -> Outcome:
        """Claim and run the job in this thread (what the huey task does)."""
        return execute_job(
            self.factory,
            job_id,
            self.handlers,
            heartbeat_s=self.heartbeat_s,
            stale_after_s=self.stale_after_s,
        )

    def reap(self) -> ReapReport:
        report = reap_stale_jobs(self.factory, self.enqueue, stale_after_s=self.stale_after_s)
        if report.requeued or report.failed:
            logger.warning(
                "stale jobs: re-queued %s, failed %s", report.requeued, report.failed
            )
        return report


class _QuietConsumer(Consumer):
    def _set_signal_handlers(self) -> None:
        # Inside uvicorn the server owns SIGINT/SIGTERM; stop() is called from the lifespan.
        return None


class EmbeddedConsumer:
    """A huey consumer running in threads of the current process."""

    def __init__(self, system: JobSystem, *, workers: int = 1) -> None:
        self._consumer = _QuietConsumer(
            system.huey, workers=workers, periodic=True, initial_delay=0.1, max_delay=2.0
        )

    def start(self) -> None:
        self._consumer.start()

    def stop(self) -> None:
        self._consumer.stop(graceful=True)


def job_system_from_settings(
    settings: Settings, factory: sessionmaker[Session], **kwargs: Any
) -> JobSystem:
    return JobSystem(make_huey(settings), factory, **kwargs)
