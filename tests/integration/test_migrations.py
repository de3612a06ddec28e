"""Migrations: up, down and up again on both databases, and no drift from the models."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Column, Integer, MetaData, inspect

import service.db.models  # noqa: F401  (every table on Base.metadata)
from service.db.base import Base
from service.db.engine import make_engine
from service.db.migrate import alembic_config, downgrade, migrate


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return set(inspect(conn).get_table_names()) - {"alembic_version"}
    finally:
        engine.dispose()


def _drift(url: str, metadata: MetaData = Base.metadata) -> list[object]:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            context = MigrationContext.configure(conn, opts={"compare_type": True})
            return list(compare_metadata(context, metadata))
    finally:
        engine.dispose()


def test_upgrade_downgrade_upgrade_leaves_no_drift(fresh_database_url: str) -> None:
    migrate(fresh_database_url)
    assert _tables(fresh_database_url) == set(Base.metadata.tables)
    assert _drift(fresh_database_url) == []
    downgrade(fresh_database_url, "base")
    assert _tables(fresh_database_url) == set()
    migrate(fresh_database_url)
    assert _drift(fresh_database_url) == []


def test_the_revision_chain_is_linear_and_starts_with_the_study_schema() -> None:
    script = ScriptDirectory.from_config(alembic_config("sqlite://"))
    assert len(script.get_heads()) == 1
    base = script.get_revision("0001")
    assert base is not None and base.down_revision is None
    assert "study" in (base.module.__file__ or "")


def test_drift_is_detected_when_a_model_changes(fresh_database_url: str) -> None:
    """The drift check can fail: a column the migrations do not create is reported."""
    migrate(fresh_database_url)
    changed = MetaData(naming_convention=Base.metadata.naming_convention)
    for table in Base.metadata.sorted_tables:
        table.to_metadata(changed)
    changed.tables["study"].append_column(Column("not_migrated", Integer, nullable=True))
    diffs = _drift(fresh_database_url, changed)
    assert any("not_migrated" in str(diff) for diff in diffs)
