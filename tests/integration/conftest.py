"""Shared database fixtures: every integration test runs on SQLite and on PostgreSQL.

* ``database_url`` (session scope, parametrised ``sqlite`` / ``postgres``): an empty database, a
  temporary SQLite file or a fresh PostgreSQL database ``demeanor_test_<hex>`` on 127.0.0.1:5432
  dropped at the end. Without a reachable server the postgres half skips with the reason, except
  under ``CI=true`` where it fails.
* ``migrated_url`` (session scope): the same database migrated to head once.
* ``sessionmaker_`` (per test): sessions bound to one connection inside an outer transaction
  (``join_transaction_mode="create_savepoint"``) that is rolled back after the test, so a test sees
  only its own rows and can assert exact counts. ``session.commit()`` inside works as usual.
* ``factory`` (per test): a plain sessionmaker on ``migrated_url``, whose commits are real (the
  tests using it store what they need under their own names, a trained model for instance).
* ``app`` / ``client`` (per test): ``create_app(Settings(database_url=migrated_url,
  embedded_worker=False, data_dir=tmp_path))`` and a ``TestClient`` running its lifespan. These
  commit for real into the shared migrated database, so tests using them must create their own
  uniquely named rows (``unique_slug`` helps) and count only those.
* ``fresh_database_url`` (per test, parametrised like ``database_url``): an empty database of its
  own, for tests that migrate up and down or need exclusive tables.
* ``@pytest.mark.only_database("postgres")`` (or ``"sqlite"``): a test of what one database
  alone does; its half for the other database is deselected at collection rather than skipped,
  so that the skips the suite reports are only the ones that mean something is missing.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy.orm import Session, sessionmaker

from service.db.engine import make_engine, make_sessionmaker
from service.db.migrate import migrate

IN_CI = os.environ.get("CI", "").lower() == "true"
POSTGRES_ADMIN_URL = os.environ.get(
    "DEMEANOR_TEST_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test"
)
DATABASE_KINDS = ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)]


def _postgres_unavailable(reason: str) -> None:
    message = f"PostgreSQL at {POSTGRES_ADMIN_URL} is not usable: {reason}"
    if IN_CI:
        pytest.fail(message)
    pytest.skip(message)


def _admin_connection() -> Any:
    import psycopg

    try:
        return psycopg.connect(POSTGRES_ADMIN_URL, autocommit=True, connect_timeout=3)
    except psycopg.OperationalError as exc:
        _postgres_unavailable(str(exc).strip().splitlines()[0] if str(exc) else repr(exc))
        raise  # unreachable: skip/fail raise


def _sqlalchemy_postgres_url(database: str) -> str:
    base = POSTGRES_ADMIN_URL.rsplit("/", 1)[0].replace("postgresql://", "postgresql+psycopg://", 1)
    return f"{base}/{database}"


def _create_database(kind: str, folder: Path) -> tuple[str, Callable[[], None]]:
    """Create an empty database of ``kind``; return its URL and a function that drops it."""
    if kind == "sqlite":
        path = folder / f"demeanor_{secrets.token_hex(4)}.db"

        def drop_sqlite() -> None:
            for suffix in ("", "-wal", "-shm"):
                Path(f"{path}{suffix}").unlink(missing_ok=True)

        return f"sqlite:///{path}", drop_sqlite
    name = f"demeanor_test_{secrets.token_hex(6)}"
    with _admin_connection() as conn:
        conn.execute(f'CREATE DATABASE "{name}"')

    def drop_postgres() -> None:
        with _admin_connection() as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    return _sqlalchemy_postgres_url(name), drop_postgres


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Deselect the other database's half of each ``only_database`` test."""
    kept, deselected = [], []
    for item in items:
        marker = item.get_closest_marker("only_database")
        callspec = getattr(item, "callspec", None)
        kind = callspec.params.get("database_kind") if callspec is not None else None
        if marker is not None and kind is not None and kind != marker.args[0]:
            deselected.append(item)
        else:
            kept.append(item)
    if deselected:
        config.hook.pytest_deselected(items=deselected)
        items[:] = kept


@pytest.fixture(scope="session", params=DATABASE_KINDS)
def database_kind(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="session")
def database_url(database_kind: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    url, drop = _create_database(database_kind, tmp_path_factory.mktemp("db"))
    try:
        yield url
    finally:
        drop()


@pytest.fixture
def fresh_database_url(database_kind: str, tmp_path: Path) -> Iterator[str]:
    url, drop = _create_database(database_kind, tmp_path)
    try:
        yield url
    finally:
        drop()


@pytest.fixture(scope="session")
def migrated_url(database_url: str) -> str:
    migrate(database_url)
    return database_url


@pytest.fixture
def sessionmaker_(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated_url)
    connection = engine.connect()
    outer = connection.begin()
    try:
        yield sessionmaker(
            bind=connection,
            expire_on_commit=False,
            join_transaction_mode="create_savepoint",
        )
    finally:
        outer.rollback()
        connection.close()
        engine.dispose()


@pytest.fixture
def factory(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated_url)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.fixture
def unique_slug() -> Callable[[str], str]:
    """``unique_slug("journey")`` -> ``"journey-3f9a1c2b"``: a study slug no other test uses."""
    return lambda prefix="study": f"{prefix}-{secrets.token_hex(4)}"


@pytest.fixture
def app(migrated_url: str, tmp_path: Path) -> Any:
    from service.config import Settings
    from service.web.app import create_app

    return create_app(
        # No background cache build: this database holds every test's studies.
        Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path,
                 warm_stimuli=False)
    )


@pytest.fixture
def client(app: Any) -> Iterator[Any]:
    from fastapi.testclient import TestClient

    with TestClient(app) as test_client:
        yield test_client


def create_test_study(
    factory: sessionmaker[Session],
    slug: str,
    *,
    datasets: tuple[tuple[str, int, int], ...] = (("A", 6, 3),),
    attention_checks: int = 1,
    status: str = "open",
    abandon_after_s: int = 1800,
    n_frames: int = 40,
    prolific_completion_url: str | None = None,
) -> str:
    """Create study ``slug`` with synthetic gaits: ``datasets`` are (name, n_gaits, subset).

    Commits through ``factory`` (a real or the transactional sessionmaker) and returns the slug.
    """
    import zlib

    import numpy as np

    from service.core.gait.synth import random_walker_params, synthesize_walk
    from service.core.study.design import default_attention_check
    from service.db.engine import session_scope
    from service.studies.setup import DatasetSpec, add_gaits, create_study

    rng = np.random.default_rng(zlib.crc32(slug.encode()))  # stable across runs
    with session_scope(factory) as session:
        create_study(
            session,
            slug=slug,
            title=f"Study {slug}",
            datasets=[DatasetSpec(name, subset) for name, _n, subset in datasets],
            attention_checks=[default_attention_check()] * attention_checks,
            status=status,
            abandon_after_s=abandon_after_s,
            completion_code=f"CODE-{slug}",
            prolific_completion_url=prolific_completion_url,
        )
        for name, n_gaits, subset in datasets:
            gaits = [
                (
                    f"{name}_{i:03d}",
                    synthesize_walk(random_walker_params(rng), n_frames=n_frames, fps=30.0),
                )
                for i in range(n_gaits)
            ]
            add_gaits(session, slug, name, gaits, subset_size=subset)
    return slug


@pytest.fixture
def study_factory(unique_slug: Callable[[str], str]) -> Callable[..., str]:
    """``study_factory(sessionmaker, prefix="s", **create_test_study options)`` -> a new slug."""

    def make(factory: sessionmaker[Session], prefix: str = "study", **options: Any) -> str:
        return create_test_study(factory, unique_slug(prefix), **options)

    return make
