"""Request-scoped dependencies: the database session and the settings.

Use the ``DbSession`` and ``SettingsDep`` aliases in route signatures. ``DbSession`` ends with
``scope="function"``: the commit happens before the response is sent, so a client is never told
"stored" about a transaction that then fails to commit.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request
from sqlalchemy.exc import DBAPIError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from sqlalchemy.orm import Session

from service.config import Settings
from service.db.engine import POOL_TIMEOUT_S, WriteLockTimeout, begin_write

__all__ = [
    "LANE_CONNECTIONS",
    "MAX_CONCURRENT_SESSIONS",
    "RETRY_AFTER_S",
    "DbSession",
    "SettingsDep",
    "engine_pool_options",
    "get_db",
    "get_settings_dep",
    "is_saturation",
]

_log = logging.getLogger(__name__)
_READ_ONLY_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
# Seconds a client should wait before retrying a 503 (the study page and the crowd retry).
RETRY_AFTER_S = 1
# PostgreSQL SQLSTATEs that mean "busy, try again": serialization failure, deadlock, too many
# connections, lock not available.
_RETRYABLE_PG_CODES = frozenset({"40001", "40P01", "53300", "55P03"})
_SQLITE_BUSY_TEXTS = ("database is locked", "database is busy")


def is_saturation(exc: BaseException) -> bool:
    """True for the errors that mean the database is busy, not that the request is wrong.

    A pool wait past its timeout, this process' SQLite write lock past its wait, SQLite's
    "database is locked" (another process held it past the busy timeout), and PostgreSQL's
    retryable states. Nothing was stored: the unit of work rolls back, so a retry is safe.
    """
    if isinstance(exc, PoolTimeout | WriteLockTimeout):
        return True
    if isinstance(exc, DBAPIError):
        code = getattr(exc.orig, "sqlstate", None) or getattr(exc.orig, "pgcode", None)
        if code in _RETRYABLE_PG_CODES:
            return True
        text = str(exc.orig).lower()
        return any(t in text for t in _SQLITE_BUSY_TEXTS)
    return False


def get_db(request: Request) -> Iterator[Session]:
    """One session per request: commit once on success, roll back on any error.

    Requests that may write (anything but GET/HEAD/OPTIONS) begin with ``begin_write`` so that
    on SQLite they wait for the write lock instead of failing on a stale snapshot.
    """
    session: Session = request.app.state.sessionmaker()
    try:
        if request.method not in _READ_ONLY_METHODS:
            begin_write(session)
        yield session
        session.commit()
    except BaseException as exc:
        session.rollback()
        if is_saturation(exc):
            _log.warning("503 on %s %s: %s", request.method, request.url.path, exc)
            raise HTTPException(
                status_code=503,
                detail=(
                    "the server is busy (every database connection or its write lock stayed "
                    f"taken); nothing was stored, retry in {RETRY_AFTER_S} s"
                ),
                headers={"Retry-After": str(RETRY_AFTER_S)},
            ) from exc
        raise
    finally:
        session.close()


def get_settings_dep(request: Request) -> Settings:
    """The settings the app was created with (not the environment's, in tests)."""
    settings: Settings = request.app.state.settings
    return settings


# At most this many requests of one process hold a database session at once; the others wait
# without occupying a worker thread. It must stay below the thread pool (40 threads): a request
# that holds SQLite's write lock (or a PostgreSQL row lock) needs a free thread to run its route
# and its commit, and threads blocked on that lock must never be all there are. Measured: 50
# concurrent sign-ups without this limit deadlocked until the pool timeout.
MAX_CONCURRENT_SESSIONS = 16

# Requests outside the cap that open a session of their own (the admin pages' login, the job
# system) get the few extra connections, so the capped ones never wait for the pool.
_POOL_EXTRA = 4


# The participant lane's own connection from the pool on SQLite (service.web.participant_lane),
# held apart from the routes' share. On PostgreSQL the lane opens asyncpg connections of its own,
# outside this pool (LANE_POSTGRES_CONNECTIONS there).
LANE_CONNECTIONS = 1


def engine_pool_options() -> dict[str, Any]:
    """``create_engine`` pool options sized to the session cap and the participant lane: a
    capped request never waits for a connection."""
    return {
        "pool_size": MAX_CONCURRENT_SESSIONS + LANE_CONNECTIONS,
        "max_overflow": _POOL_EXTRA,
        "pool_timeout": POOL_TIMEOUT_S,
    }


DbSession = Annotated[
    Session, Depends(get_db, scope="function", max_concurrency=MAX_CONCURRENT_SESSIONS)
]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
