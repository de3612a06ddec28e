"""Open a database that must already hold Demeanor's schema, and explain database failures.

The read-only commands (``analyze --study``, ``export``, ``train``, ``classify``) never migrate:
they open the database with :func:`open_existing_database`, which refuses, in one clear line, a
SQLite file that does not exist (without creating an empty one, as connecting would), a database
without Demeanor's tables or at an older schema revision, an unparsable URL and an unreachable
server. :func:`explain_database_error` turns the same failures, raised anywhere in a command, into
that one line for the command-line shell. URLs are always shown with the password hidden.
"""

from __future__ import annotations

import re
from pathlib import Path

from sqlalchemy import Engine, inspect, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import (
    ArgumentError,
    DBAPIError,
    InterfaceError,
    OperationalError,
    SQLAlchemyError,
)

from service.db.engine import make_engine
from service.errors import ServiceUnavailable

__all__ = [
    "CORE_TABLE",
    "SETTING",
    "DatabaseNotReady",
    "check_existing_database",
    "check_schema",
    "explain_database_error",
    "open_existing_database",
    "shown_url",
]

SETTING = "DEMEANOR_DATABASE_URL"
# A table of the first migration: present in every migrated Demeanor database.
CORE_TABLE = "study"
_VERSION_TABLE = "alembic_version"
_MIGRATE_HINT = "run `demeanor serve` (which migrates) first"
# The database drivers a URL may name; a missing one is a setting problem, not a bug.
_DRIVER_MODULES = frozenset({"psycopg", "psycopg2", "pg8000", "asyncpg", "pymysql", "MySQLdb"})
_PASSWORD_IN_URL = re.compile(r"(://[^:/@\s]*:)[^@\s]*@")


class DatabaseNotReady(ServiceUnavailable):
    """The configured database cannot be used as it is; the message says why and what to do."""


def shown_url(url: str) -> str:
    """``url`` with its password replaced by ``***``, also when it does not parse."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except (ArgumentError, ValueError, TypeError):
        return _PASSWORD_IN_URL.sub(r"\1***@", url)


def _driver_message(exc: BaseException) -> str:
    """The driver's own message on one line, without SQLAlchemy's SQL echo and links."""
    orig = exc.orig if isinstance(exc, DBAPIError) and exc.orig is not None else exc
    lines = [line.strip() for line in str(orig).splitlines() if line.strip()]
    return " ".join(lines) or type(orig).__name__


def _no_tables(url: str, detail: str = "has no Demeanor tables") -> DatabaseNotReady:
    return DatabaseNotReady(f"the database {shown_url(url)} {detail}; {_MIGRATE_HINT}")


def _head_revisions() -> set[str]:
    from alembic.script import ScriptDirectory

    from service.db.migrate import REPO_ROOT

    folder = REPO_ROOT / "migrations"
    if not folder.is_dir():  # an installation without its migrations: skip the revision check
        return set()
    return set(ScriptDirectory(str(folder)).get_heads())


def _missing_sqlite_file(url: str) -> DatabaseNotReady | None:
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite":
        return None
    database = parsed.database
    if database in (None, "", ":memory:"):
        return _no_tables(url, "is an in-memory SQLite database, which has no Demeanor tables")
    if str(database).startswith("file:"):  # a URI filename: left to SQLite to interpret
        return None
    path = Path(str(database))
    if not path.is_file():
        what = "is a folder, not a SQLite file" if path.is_dir() else f"does not exist (no {path})"
        return _no_tables(url, what)
    return None


def check_schema(engine: Engine, url: str) -> None:
    """Raise :class:`DatabaseNotReady` unless ``engine``'s database holds the migrated schema."""
    try:
        with engine.connect() as connection:
            tables = set(inspect(connection).get_table_names())
            if CORE_TABLE not in tables or _VERSION_TABLE not in tables:
                raise _no_tables(url)
            versions = set(
                connection.execute(text(f"SELECT version_num FROM {_VERSION_TABLE}")).scalars()
            )
    except SQLAlchemyError as exc:
        raise DatabaseNotReady(_describe_unusable(url, exc)) from None
    heads = _head_revisions()
    if heads and versions != heads:
        found = ", ".join(sorted(versions)) or "none"
        raise _no_tables(
            url,
            f"is at schema revision {found}, this Demeanor expects {', '.join(sorted(heads))}",
        )


def _describe_unusable(url: str, exc: BaseException) -> str:
    return f"cannot use the database {shown_url(url)} (setting {SETTING}): {_driver_message(exc)}"


def open_existing_database(url: str) -> Engine:
    """An engine on the database at ``url``, which must already be migrated to head.

    Raises
    ------
    DatabaseNotReady
        For an unparsable URL, a SQLite file that does not exist (none is created), a server
        that does not answer, a database without Demeanor's tables (``study`` and the Alembic
        version table) or at another schema revision. The message names the URL with its
        password hidden and says to run ``demeanor serve`` (which migrates).
    """
    try:
        missing = _missing_sqlite_file(url)
        if missing is not None:
            raise missing
        engine = make_engine(url)
    except (ArgumentError, ModuleNotFoundError) as exc:
        message = explain_database_error(exc, url)
        raise DatabaseNotReady(message or str(exc)) from None
    try:
        check_schema(engine, url)
    except BaseException:
        engine.dispose()
        raise
    return engine


def check_existing_database(url: str) -> None:
    """Raise :class:`DatabaseNotReady` unless ``url`` is a migrated database (see above)."""
    open_existing_database(url).dispose()


def explain_database_error(exc: BaseException, url: str) -> str | None:
    """One line naming the database (password hidden) and the cause, or None when ``exc`` is
    not a database-setup failure (a programming error keeps its traceback)."""
    if isinstance(exc, ArgumentError):
        return (
            f"the database URL {shown_url(url)!r} (setting {SETTING}) is not usable: {exc}; "
            "expected sqlite:///PATH or postgresql+psycopg://USER@HOST:PORT/DATABASE"
        )
    if isinstance(exc, ModuleNotFoundError):
        if exc.name in _DRIVER_MODULES:
            return (
                f"the database URL {shown_url(url)!r} (setting {SETTING}) needs the driver "
                f"{exc.name!r}, which is not installed; use postgresql+psycopg://... or sqlite:///"
            )
        return None
    # The driver's own errors may be raised outside SQLAlchemy (psycopg.OperationalError).
    from_driver = type(exc).__module__.split(".")[0] in _DRIVER_MODULES
    if not (from_driver or isinstance(exc, SQLAlchemyError)):
        return None
    message = _driver_message(exc)
    sqlstate = getattr(getattr(exc, "orig", exc), "sqlstate", None)
    if "no such table" in message or sqlstate == "42P01":  # 42P01: PostgreSQL undefined_table
        return f"the database {shown_url(url)} has no Demeanor tables ({message}); {_MIGRATE_HINT}"
    if isinstance(exc, OperationalError | InterfaceError) or (
        from_driver and type(exc).__name__ in ("OperationalError", "InterfaceError")
    ):
        return _describe_unusable(url, exc)
    return None
