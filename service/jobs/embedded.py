"""The app's job system: built in the lifespan, with a consumer thread when embedded.

``start_jobs(app.state, settings)`` puts a ``JobSystem`` on ``state.jobs`` and, with
``settings.embedded_worker`` (the single-machine default), starts a huey consumer thread in
this process; ``stop()`` stops it at shutdown, letting a running job finish its step. With
several replicas, set ``DEMEANOR_EMBEDDED_WORKER=false`` and run ``python -m
service.jobs.worker`` processes against a shared queue (``DEMEANOR_QUEUE_BACKEND=redis`` or
``postgres``).
"""

from __future__ import annotations

import logging
from typing import Any

from service.config import Settings
from service.jobs.system import EmbeddedConsumer, JobSystem, job_system_from_settings

__all__ = ["JobsHandle", "start_jobs"]

logger = logging.getLogger(__name__)


class JobsHandle:
    def __init__(self, system: JobSystem, consumer: EmbeddedConsumer | None) -> None:
        self.system = system
        self.consumer = consumer

    def stop(self) -> None:
        if self.consumer is not None:
            self.consumer.stop()
            self.consumer = None
        self.system.huey.storage.close()  # the queue's connection (PostgreSQL warns if left)


def start_jobs(state: Any, settings: Settings) -> JobsHandle:
    """Build the job system on ``state.jobs`` (needs ``state.sessionmaker``); maybe consume."""
    system = job_system_from_settings(settings, state.sessionmaker)
    state.jobs = system
    consumer = None
    if settings.embedded_worker:
        consumer = EmbeddedConsumer(system)
        consumer.start()
        logger.info("embedded job worker started (queue: %s)", settings.queue_backend)
    return JobsHandle(system, consumer)
