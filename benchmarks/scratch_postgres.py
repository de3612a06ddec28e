"""A PostgreSQL database made for one benchmark run and dropped after it, also after an error.

The server is the local one the tests use (``DEMEANOR_TEST_POSTGRES_URL``, default
``postgresql://postgres@127.0.0.1:5432/test``, connected to as admin). ``scratch_database``
yields the new database's libpq URL (``postgresql://...``); callers change the scheme for their
driver (SQLAlchemy's ``postgresql+psycopg://``, psiTurk's ``postgres://``).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager

import psycopg

ADMIN_URL = os.environ.get(
    "DEMEANOR_TEST_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test"
)


@contextmanager
def scratch_database(prefix: str) -> Iterator[str]:
    """A new database ``{prefix}_{random hex}``: its URL, dropped (WITH FORCE) at exit."""
    name = f"{prefix}_{secrets.token_hex(5)}"
    with psycopg.connect(ADMIN_URL, autocommit=True, connect_timeout=5) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"{ADMIN_URL.rsplit('/', 1)[0]}/{name}"
    finally:
        with psycopg.connect(ADMIN_URL, autocommit=True, connect_timeout=5) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def sqlalchemy_url(url: str) -> str:
    """The same database for SQLAlchemy with psycopg 3."""
    return url.replace("postgresql://", "postgresql+psycopg://", 1)
