"""Running one job: claim its row, beat a heartbeat while the handler works, record the outcome.

A handler is ``handler(session_factory, job_id, params, progress) -> result`` where
``progress(fraction, message)`` records how far it is. The claim is one conditional UPDATE (see
``service.db.repositories.jobs.claim_job``), so a task delivered twice, or picked up by two
workers, runs once; a job whose worker died is claimable again once its heartbeat is stale.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from collections.abc import Callable, Mapping
from datetime import timedelta
from typing import Any, Literal, Protocol

from sqlalchemy.orm import Session, sessionmaker

from service.db.base import utcnow
from service.db.engine import session_scope
from service.db.repositories import jobs as job_rows
from service.errors import DemeanorError

__all__ = [
    "DEFAULT_HEARTBEAT_S",
    "DEFAULT_STALE_AFTER_S",
    "JobHandler",
    "Outcome",
    "ProgressFn",
    "execute_job",
]

logger = logging.getLogger(__name__)

DEFAULT_HEARTBEAT_S = 5.0
# A running job whose heartbeat is older than this is taken to have lost its worker.
DEFAULT_STALE_AFTER_S = 60.0
# Progress writes closer together than this are coalesced (the heartbeat thread covers liveness).
_PROGRESS_MIN_INTERVAL_S = 0.25

Outcome = Literal["succeeded", "failed", "not-claimed"]


class ProgressFn(Protocol):
    def __call__(self, fraction: float, message: str | None = None) -> None: ...


JobHandler = Callable[
    [sessionmaker[Session], int, Mapping[str, Any], ProgressFn], dict[str, Any]
]


class _Progress:
    """Writes progress to the job row, at most a few times a second, in its own transaction."""

    def __init__(self, factory: sessionmaker[Session], job_id: int) -> None:
        self._factory = factory
        self._job_id = job_id
        self._last_write = 0.0
        self._last_message: str | None = None
        self._lock = threading.Lock()

    def __call__(self, fraction: float, message: str | None = None) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        now = time.monotonic()
        with self._lock:
            changed = message is not None and message != self._last_message
            if not changed and now - self._last_write < _PROGRESS_MIN_INTERVAL_S:
                return
            self._last_write = now
            if message is not None:
                self._last_message = message
        with session_scope(self._factory) as session:
            job_rows.record_progress(session, self._job_id, progress=fraction, message=message)

    def beat(self) -> None:
        with session_scope(self._factory) as session:
            job_rows.record_progress(session, self._job_id)


def _heartbeat_loop(progress: _Progress, stop: threading.Event, every_s: float) -> None:
    while not stop.wait(every_s):
        try:
            progress.beat()
        except Exception:  # a missed beat is not fatal; the next one may succeed
            logger.exception("heartbeat of a running job failed")


def execute_job(
    factory: sessionmaker[Session],
    job_id: int,
    handlers: Mapping[str, JobHandler],
    *,
    heartbeat_s: float = DEFAULT_HEARTBEAT_S,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
) -> Outcome:
    """Claim and run job ``job_id``; ``"not-claimed"`` if it is done or held by a live worker."""
    stale_before = utcnow() - timedelta(seconds=stale_after_s)
    with session_scope(factory) as session:
        if not job_rows.claim_job(session, job_id, stale_before=stale_before):
            return "not-claimed"
        job = job_rows.get_job(session, job_id)
        kind, params = job.kind, dict(job.params)
    handler = handlers.get(kind)
    if handler is None:
        with session_scope(factory) as session:
            job_rows.fail_job(
                session, job_id, error=f"job kind {kind!r} is unknown; known: {sorted(handlers)}"
            )
        return "failed"
    progress = _Progress(factory, job_id)
    stop = threading.Event()
    beater = threading.Thread(
        target=_heartbeat_loop, args=(progress, stop, heartbeat_s), daemon=True,
        name=f"job-{job_id}-heartbeat",
    )
    beater.start()
    error: str | None = None
    result: dict[str, Any] = {}
    try:
        result = handler(factory, job_id, params, progress)
    except (DemeanorError, ValueError) as exc:
        # Expected errors (bad input, too few ratings): retrying would fail the same way.
        error = str(exc)
    except Exception as exc:
        logger.error("job %s (%s) crashed:\n%s", job_id, kind, traceback.format_exc())
        error = f"{type(exc).__name__}: {exc}"
    finally:
        stop.set()
        beater.join()
    with session_scope(factory) as session:
        if error is None:
            job_rows.finish_job(session, job_id, result=result, message="done")
            return "succeeded"
        job_rows.fail_job(session, job_id, error=error)
        return "failed"
