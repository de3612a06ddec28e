"""Alembic environment: every ORM module's tables (service.db.models imports them all).

The URL comes from ``config.attributes["url"]`` (set by ``service.db.migrate``), else
``sqlalchemy.url`` in the config, else the application settings (``DEMEANOR_DATABASE_URL``).
SQLite runs in batch mode so ALTERs work there too, with foreign keys off while migrating: batch
mode rebuilds a table by copying it, dropping the original and renaming the copy, and with
foreign keys on, dropping a referenced table first deletes (or cascades to) the rows that
reference it. SQLite's own procedure for such changes turns them off, checks the keys at the
end (``PRAGMA foreign_key_check``) and turns them back on; so does ``_run``.
"""

from __future__ import annotations

from typing import Any

from alembic import context

import service.db.models  # noqa: F401  (registers every table on Base.metadata)
from service.db.base import Base
from service.db.engine import make_engine

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = config.attributes.get("url") or config.get_main_option("sqlalchemy.url")
    if url:
        return str(url)
    from service.config import get_settings

    return get_settings().database_url


def run_migrations_offline() -> None:
    url = _url()
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=url.startswith("sqlite"),
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = make_engine(_url())
    try:
        with engine.connect() as conn:
            _run(conn)
    finally:
        engine.dispose()


def _run(connection: Any) -> None:
    sqlite = connection.dialect.name == "sqlite"
    if sqlite:
        # Outside any transaction (a PRAGMA inside one is ignored): on the driver's connection,
        # which has not begun one yet.
        _sqlite_foreign_keys(connection, on=False)
    try:
        context.configure(
            connection=connection,
            target_metadata=target_metadata,
            render_as_batch=sqlite,
            compare_type=True,
        )
        with context.begin_transaction():
            context.run_migrations()
            if sqlite:
                broken = connection.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                if broken:
                    raise RuntimeError(
                        f"the migration left {len(broken)} rows whose foreign keys point "
                        f"nowhere (first: {tuple(broken[0])}); nothing was committed"
                    )
        if connection.in_transaction():
            connection.commit()
    finally:
        if sqlite:
            if connection.in_transaction():
                connection.rollback()
            _sqlite_foreign_keys(connection, on=True)


def _sqlite_foreign_keys(connection: Any, *, on: bool) -> None:
    connection.connection.dbapi_connection.execute(f"PRAGMA foreign_keys={'ON' if on else 'OFF'}")


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
