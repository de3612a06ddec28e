"""Bring a database to the newest schema: ``migrate(url)`` is ``alembic upgrade head``."""

from __future__ import annotations

import fcntl
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

__all__ = ["REPO_ROOT", "alembic_config", "downgrade", "migrate", "startup_lock"]

# Any fixed 64-bit number: the advisory-lock key under which replicas take turns at start-up.
_STARTUP_LOCK_KEY = 0x64656D65616E6F72 & 0x7FFFFFFFFFFFFFFF
_PROCESS_LOCK = threading.Lock()

# The migrations folder sits beside the package (an editable install, as the README's command does).
REPO_ROOT = Path(__file__).resolve().parents[2]


def alembic_config(url: str) -> Config:
    """An Alembic config for ``url`` using the repository's alembic.ini and migrations/."""
    ini = REPO_ROOT / "alembic.ini"
    if not ini.is_file():
        raise FileNotFoundError(
            f"alembic.ini not found at {ini}; install the project from its source tree "
            "(pip install -e .) so the migrations are available"
        )
    config = Config(str(ini))
    config.set_main_option("script_location", str(REPO_ROOT / "migrations"))
    config.attributes["url"] = url
    return config


def migrate(url: str, revision: str = "head") -> None:
    """Upgrade the database at ``url`` to ``revision`` (default: the newest)."""
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    """Downgrade the database at ``url`` to ``revision`` (default: empty)."""
    command.downgrade(alembic_config(url), revision)


@contextmanager
def startup_lock(url: str) -> Iterator[None]:
    """Hold a database-wide lock while one process migrates and seeds.

    Several replicas started together on one database would otherwise race through the same
    migration, or all find the database empty and all seed the demo study. PostgreSQL gets a
    session advisory lock, a SQLite file an exclusive ``flock`` on a lock file beside it; within
    one process a mutex is taken too, because Alembic's migration context is process-global.
    """
    parsed = make_url(url)
    backend, database = parsed.get_backend_name(), parsed.database
    with _PROCESS_LOCK:
        if backend == "postgresql":
            with _postgres_advisory_lock(url):
                yield
        elif backend == "sqlite" and database not in (None, "", ":memory:"):
            with _file_lock(Path(f"{database}.startup-lock")):
                yield
        else:
            yield


@contextmanager
def _postgres_advisory_lock(url: str) -> Iterator[None]:
    engine = create_engine(url)
    try:
        with engine.connect() as connection:
            connection.execute(text("SELECT pg_advisory_lock(:key)"), {"key": _STARTUP_LOCK_KEY})
            connection.commit()
            try:
                yield
            finally:
                connection.execute(
                    text("SELECT pg_advisory_unlock(:key)"), {"key": _STARTUP_LOCK_KEY}
                )
                connection.commit()
    finally:
        engine.dispose()


@contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
