"""PostgreSQL connections that plain, synchronous code drives without blocking the event loop.

The participant lane's units of work are ordinary functions (``service.studies.lane`` over
``service.db.repositories.lane``), the same for both databases. SQLite runs them synchronously
on the event loop: a local file answers in microseconds. On PostgreSQL every result waits for a
round trip, and a unit of work that meets a row lock waits for it. Run synchronously on the
loop, those waits stalled every other request of the process; in worker threads they cost two
thread hops and GIL hand-offs per request.

Here a unit of work runs in a greenlet (``run_awaiting``: SQLAlchemy's asyncio bridge,
``greenlet_spawn``) on an asyncpg connection. Each statement it executes through an
``AwaitingCursor`` awaits the connection (``await_only``): the greenlet is suspended and the
loop serves other requests meanwhile, then resumes it with the rows. The code itself stays
synchronous and shared with SQLite.

Why asyncpg beside psycopg (which the ORM and the migrations use): a statement's round trip
costs the app about 40 % of the CPU it costs on psycopg's asyncio connection, and two thirds of
what it costs on psycopg's blocking one (BENCHMARKS.md), and the lane sends thousands of them a
second. asyncpg prepares each statement once per connection and caches it.

The statements arrive with named parameters (``:name``, as ``lane_repo`` writes them for both
databases) and are rewritten once each to asyncpg's ``$1, $2, ...``. JSON columns
come back as text (as from SQLite); timestamps as aware datetimes in UTC.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import asyncpg
from sqlalchemy import Engine
from sqlalchemy.engine import Dialect
from sqlalchemy.util import await_only, greenlet_spawn

__all__ = ["AwaitingConnection", "AwaitingCursor", "connect_awaiting", "run_awaiting"]

T = TypeVar("T")
_log = logging.getLogger(__name__)
# ``:name``, not a ``::type`` cast nor part of a word.
_NAMED = re.compile(r"(?<![:\w]):(\w+)")
# Text with named parameters -> (asyncpg text, parameter names in $n order).
_positional: dict[str, tuple[str, tuple[str, ...]]] = {}


def _to_positional(query: str) -> tuple[str, tuple[str, ...]]:
    found = _positional.get(query)
    if found is None:
        names: list[str] = []

        def number(match: re.Match[str]) -> str:
            name = match.group(1)
            if name not in names:
                names.append(name)
            return f"${names.index(name) + 1}"

        found = (_NAMED.sub(number, query), tuple(names))
        _positional[query] = found
    return found


class AwaitingCursor:
    """A DBAPI-style cursor over an asyncpg connection; usable only inside ``run_awaiting``
    (each ``execute`` awaits the connection). A statement's rows are read with it."""

    __slots__ = ("_connection", "_rows")

    def __init__(self, connection: asyncpg.Connection) -> None:
        self._connection = connection
        self._rows: list[Any] = []

    def execute(self, query: str, params: Mapping[str, Any] | None = None) -> AwaitingCursor:
        text, names = _to_positional(query)
        args = [params[name] for name in names] if params else []
        self._rows = await_only(self._connection.fetch(text, *args))
        return self

    def executemany(self, query: str, params_seq: Sequence[Mapping[str, Any]]) -> None:
        text, names = _to_positional(query)
        await_only(self._connection.executemany(
            text, [[params[name] for name in names] for params in params_seq]
        ))

    def fetchone(self) -> tuple[Any, ...] | None:
        return tuple(self._rows.pop(0)) if self._rows else None

    def fetchall(self) -> list[tuple[Any, ...]]:
        rows, self._rows = self._rows, []
        return [tuple(row) for row in rows]


class AwaitingConnection:
    """One asyncpg connection with the engine's ``dialect`` (the lane's statements take its
    parameter style and its type processors). Statements run in autocommit unless ``begin``
    opened a transaction; ``commit`` and ``rollback`` end it (and do nothing without one)."""

    __slots__ = ("_in_transaction", "dialect", "raw")

    def __init__(self, raw: asyncpg.Connection, dialect: Dialect) -> None:
        self.raw = raw
        self.dialect = dialect
        self._in_transaction = False

    def cursor(self) -> AwaitingCursor:
        return AwaitingCursor(self.raw)

    def execute(self, query: str, params: Mapping[str, Any] | None = None) -> AwaitingCursor:
        return self.cursor().execute(query, params)

    def begin(self) -> None:
        await_only(self.raw.execute("BEGIN"))
        self._in_transaction = True

    def commit(self) -> None:
        if self._in_transaction:
            self._in_transaction = False
            await_only(self.raw.execute("COMMIT"))

    def rollback(self) -> None:
        if self._in_transaction:
            self._in_transaction = False
            await_only(self.raw.execute("ROLLBACK"))

    @property
    def backend_pid(self) -> int:
        return int(self.raw.get_server_pid())

    async def aclose(self) -> None:
        """Close; what a transaction began is rolled back. Never raises: a connection being
        closed may be broken already."""
        try:
            await self.raw.close(timeout=5)
        except Exception:
            _log.debug("closing a PostgreSQL connection failed", exc_info=True)
            self.raw.terminate()


async def connect_awaiting(
    engine: Engine, *, lock_timeout: str, setup: Sequence[str] = ()
) -> AwaitingConnection:
    """A new asyncpg connection to ``engine``'s database, with ``lock_timeout`` and generic
    plans, on which the ``setup`` statements (e.g. the caller's functions in ``pg_temp``) have
    run."""
    url = engine.url.set(drivername="postgresql")
    raw = await asyncpg.connect(
        url.render_as_string(hide_password=False),
        # Generic plans: the lane's statements are key lookups whose best plan does not depend
        # on the values, and a statement taking arrays (a group of answers) was planned anew at
        # every execution otherwise, which cost the database more than running it
        # (BENCHMARKS.md).
        server_settings={"lock_timeout": lock_timeout, "plan_cache_mode": "force_generic_plan"},
    )
    try:
        for statement in setup:
            await raw.execute(statement)
    except BaseException:
        raw.terminate()
        raise
    return AwaitingConnection(raw, engine.dialect)


async def run_awaiting(function: Callable[..., T], *args: Any) -> T:
    """``function(*args)`` in a greenlet whose ``AwaitingConnection`` calls await (module
    docstring); its result, or its exception."""
    result: T = await greenlet_spawn(function, *args)
    return result
