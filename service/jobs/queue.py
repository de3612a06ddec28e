"""The huey instance for the configured backend.

``sqlite`` (the default) is a file in the data directory: no server, one machine. ``redis`` and
``postgres`` let several app replicas and worker processes share one queue; ``memory`` is for a
single process (tests). Results are not stored: the job row in the application database is the
durable record, huey only delivers "run job N".
"""

from __future__ import annotations

from pathlib import Path

from huey import Huey, MemoryHuey, PostgresHuey, RedisHuey, SqliteHuey
from sqlalchemy.engine import make_url

from service.config import Settings

__all__ = ["QUEUE_BACKENDS", "QUEUE_FILE_NAME", "make_huey", "postgres_dsn"]

QUEUE_BACKENDS = ("sqlite", "redis", "postgres", "memory")
QUEUE_FILE_NAME = "demeanor-queue.db"
_QUEUE_NAME = "demeanor"


def postgres_dsn(database_url: str) -> str:
    """A libpq DSN for a SQLAlchemy ``postgresql+psycopg://`` URL (huey speaks plain psycopg)."""
    url = make_url(database_url)
    if url.get_backend_name() != "postgresql":
        raise ValueError(
            f"queue_backend 'postgres' needs a PostgreSQL database_url; received "
            f"{url.get_backend_name()!r}"
        )
    return url.set(drivername="postgresql").render_as_string(hide_password=False)


def make_huey(settings: Settings, *, name: str = _QUEUE_NAME) -> Huey:
    """Build the queue named by ``settings.queue_backend`` (see ``QUEUE_BACKENDS``).

    ``name`` separates queues sharing one Redis or PostgreSQL server (tests use their own).
    """
    backend = settings.queue_backend
    if backend == "sqlite":
        folder = Path(settings.data_dir)
        folder.mkdir(parents=True, exist_ok=True)
        return SqliteHuey(name, filename=str(folder / QUEUE_FILE_NAME), results=False)
    if backend == "redis":
        return RedisHuey(name, url=settings.redis_url, results=False)
    if backend == "postgres":
        return PostgresHuey(name, dsn=postgres_dsn(settings.database_url), results=False)
    if backend == "memory":
        return MemoryHuey(name, results=False)
    raise ValueError(f"queue_backend is {backend!r}; allowed: {list(QUEUE_BACKENDS)}")
