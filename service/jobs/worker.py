"""A dedicated job worker: ``python -m service.jobs.worker [--workers N]``.

For deployments with several app replicas (``DEMEANOR_EMBEDDED_WORKER=false``): runs a huey
consumer for the configured queue (``DEMEANOR_QUEUE_BACKEND``) and database, with huey's own
signal handling (SIGINT/SIGTERM stop it gracefully). Its periodic reaper re-queues jobs whose
worker died.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from service.config import get_settings
from service.db.engine import make_engine, make_sessionmaker
from service.jobs.system import job_system_from_settings

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m service.jobs.worker")
    parser.add_argument("--workers", type=int, default=1, help="worker threads (default 1)")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers is {args.workers}; expected at least 1")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    settings = get_settings()
    engine = make_engine(settings.database_url, sqlite_synchronous=settings.sqlite_synchronous)
    try:
        system = job_system_from_settings(settings, make_sessionmaker(engine))
        system.reap()  # jobs orphaned while no worker ran
        system.huey.create_consumer(workers=args.workers, periodic=True).run()
    finally:
        engine.dispose()
    return 0


if __name__ == "__main__":
    sys.exit(main())
