"""Engine and session factories, and the one-commit unit of work.

SQLite (the embedded default) gets WAL journaling, a busy timeout and foreign keys on every new
connection, and ``synchronous=FULL`` unless asked otherwise (``SQLITE_SYNCHRONOUS``): each commit
then waits for the WAL to reach the disk, so an answer the server has confirmed survives a power
loss or an operating-system crash, as it does on PostgreSQL. ``NORMAL`` skips that wait (the
disk is synced at checkpoints only): still safe against the app crashing, but the last commits
before a power loss may be gone (SQLite's documentation of the pragma).

SQLite's transactions are begun explicitly (pysqlite's own implicit BEGIN is switched off, the
SQLAlchemy-documented recipe) so that a writing unit of work can start with
``BEGIN IMMEDIATE``: it then takes SQLite's single write lock up front and waits for it (busy
timeout) instead of failing with "database is locked" when its read snapshot goes stale.
PostgreSQL needs nothing special; allocation serialises with row locks (see the assignment
repository).
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import Connection, make_url
from sqlalchemy.orm import Session, sessionmaker

__all__ = [
    "POOL_TIMEOUT_S",
    "SQLITE_BUSY_TIMEOUT_MS",
    "SQLITE_SYNCHRONOUS",
    "WRITE_LOCK_WAIT_S",
    "WriteLockTimeout",
    "begin_write",
    "make_engine",
    "make_sessionmaker",
    "session_scope",
    "sqlite_write_lock",
]

SQLITE_BUSY_TIMEOUT_MS = 30_000
# The values of SQLite's synchronous pragma that make_engine accepts (module docstring).
SQLITE_SYNCHRONOUS = ("full", "normal")
# How long a unit of work of the web process waits for a pooled connection, and then (SQLite)
# for this process' write lock. Both are the same budget, well below a client's timeout (the
# crowd and the study page allow 60 s): past it the request is answered 503 with Retry-After
# (service.web.deps) instead of piling up. SQLite's busy timeout stays longer: it only covers
# writers of *other* processes (an import running next to the server).
POOL_TIMEOUT_S = 10.0
WRITE_LOCK_WAIT_S = POOL_TIMEOUT_S


class WriteLockTimeout(RuntimeError):
    """This process' SQLite write lock stayed taken for ``WRITE_LOCK_WAIT_S`` seconds."""


# Execution option read by the SQLite "begin" listener: "DEFERRED" (default) or "IMMEDIATE".
_BEGIN_MODE = "demeanor_sqlite_begin"
_write_locks: weakref.WeakKeyDictionary[Engine, threading.Lock] = weakref.WeakKeyDictionary()


def sqlite_write_lock(engine: Engine) -> threading.Lock:
    """This process' write lock of a SQLite engine (``make_engine``): every writing unit of work
    of the process holds it from its ``BEGIN IMMEDIATE`` to its commit or rollback."""
    return _write_locks[engine]


def _install_sqlite_hooks(engine: Engine, synchronous: str) -> None:
    # Writers of this process queue on a lock instead of SQLite's busy handler, which polls
    # with sleeps of up to 100 ms and made 50 concurrent sign-ups take seconds. SQLite's own
    # lock still serialises writers of other processes.
    write_lock = threading.Lock()
    _write_locks[engine] = write_lock
    holders: set[int] = set()

    def release(connection: Connection) -> None:
        key = id(connection.connection.dbapi_connection)
        if key in holders:
            holders.discard(key)
            write_lock.release()

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Hand transaction control to SQLAlchemy (we emit BEGIN ourselves, below).
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute(f"PRAGMA synchronous={synchronous.upper()}")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Connection) -> None:
        mode = connection.get_execution_options().get(_BEGIN_MODE, "DEFERRED")
        if mode not in ("DEFERRED", "IMMEDIATE"):
            raise ValueError(f"{_BEGIN_MODE}={mode!r}; allowed: 'DEFERRED' or 'IMMEDIATE'")
        if mode == "IMMEDIATE":
            # Bounded wait: the server is saturated (or a unit of work is nested inside another
            # in one thread, which would never get the lock); either way give up clearly.
            if not write_lock.acquire(timeout=WRITE_LOCK_WAIT_S):
                raise WriteLockTimeout(
                    f"the SQLite write lock of this process stayed taken for "
                    f"{WRITE_LOCK_WAIT_S:g} s (the server is saturated); try again"
                )
            holders.add(id(connection.connection.dbapi_connection))
            try:
                connection.exec_driver_sql("BEGIN IMMEDIATE")
            except BaseException:
                release(connection)
                raise
            return
        connection.exec_driver_sql(f"BEGIN {mode}")

    @event.listens_for(engine, "commit")
    def _on_commit(connection: Connection) -> None:
        # Fired before COMMIT is sent: commit first, then let the next writer in.
        try:
            dbapi_connection = connection.connection.dbapi_connection
            if dbapi_connection is not None:
                dbapi_connection.commit()
        finally:
            release(connection)

    @event.listens_for(engine, "rollback")
    def _on_rollback(connection: Connection) -> None:
        try:
            dbapi_connection = connection.connection.dbapi_connection
            if dbapi_connection is not None:
                dbapi_connection.rollback()
        finally:
            release(connection)


def make_engine(url: str, *, sqlite_synchronous: str = "full", **kwargs: Any) -> Engine:
    """Build an engine for ``url`` (``sqlite:///FILE`` or ``postgresql+psycopg://...``).

    ``sqlite_synchronous`` is SQLite's synchronous pragma, ``"full"`` or ``"normal"`` (module
    docstring); PostgreSQL ignores it. Extra keyword arguments go to
    :func:`sqlalchemy.create_engine`.
    """
    if sqlite_synchronous not in SQLITE_SYNCHRONOUS:
        raise ValueError(f"sqlite_synchronous is {sqlite_synchronous!r}; allowed: "
                         f"{', '.join(SQLITE_SYNCHRONOUS)}")
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        connect_args = dict(kwargs.pop("connect_args", {}))
        # Routes run in a thread pool; a pooled connection may serve several threads in turn.
        connect_args.setdefault("check_same_thread", False)
        connect_args.setdefault("timeout", SQLITE_BUSY_TIMEOUT_MS / 1000)
        engine = create_engine(url, connect_args=connect_args, **kwargs)
        _install_sqlite_hooks(engine, sqlite_synchronous)
        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(url, **kwargs)


def make_sessionmaker(engine: Engine | Connection, **kwargs: Any) -> sessionmaker[Session]:
    """A session factory; objects stay usable after commit (``expire_on_commit=False``)."""
    kwargs.setdefault("expire_on_commit", False)
    return sessionmaker(bind=engine, **kwargs)


def begin_write(session: Session) -> None:
    """Declare that this unit of work will write, before its first statement.

    On SQLite this begins the transaction with ``BEGIN IMMEDIATE`` (the write lock is taken now,
    waiting up to the busy timeout), which makes read-then-write units of work safe under
    concurrency. Elsewhere, or when the session has already begun (or is bound to an outer test
    connection), it does nothing.
    """
    bind = session.get_bind()
    if not isinstance(bind, Engine) or bind.dialect.name != "sqlite":
        return
    if session.in_transaction():
        return
    session.connection(execution_options={_BEGIN_MODE: "IMMEDIATE"})


@contextmanager
def session_scope(
    factory: sessionmaker[Session], *, write: bool = True
) -> Iterator[Session]:
    """One unit of work: commit once on success, roll back on any error, always close.

    ``write=True`` (the default) begins it with :func:`begin_write`.
    """
    session = factory()
    try:
        if write:
            begin_write(session)
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
