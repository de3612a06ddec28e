"""Request-scoped dependencies: the database session and the settings.

Use the ``DbSession`` and ``SettingsDep`` aliases in route signatures. ``DbSession`` ends with
``scope="function"``: the commit happens before the response is sent, so a client is never told
"stored" about a transaction that then fails to commit.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from service.config import Settings
from service.db.engine import begin_write

__all__ = ["MAX_CONCURRENT_SESSIONS", "DbSession", "SettingsDep", "get_db", "get_settings_dep"]

_READ_ONLY_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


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
    except BaseException:
        session.rollback()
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

DbSession = Annotated[
    Session, Depends(get_db, scope="function", max_concurrency=MAX_CONCURRENT_SESSIONS)
]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
