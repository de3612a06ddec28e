"""Migrations: up, down and up again on both databases, and no drift from the models."""

from __future__ import annotations

import pytest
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


def test_revision_0005_moves_the_allocation_counters_and_keeps_every_row(
    fresh_database_url: str,
) -> None:
    """Revision 0005 rebuilds ``stimulus`` on SQLite: the counters must survive both ways, and
    nothing that references a stimulus (trials, features) may be lost to the rebuild."""
    from sqlalchemy import text

    from service.db.engine import make_sessionmaker
    from service.studies.sessions import SignUp, start_session
    from tests.integration.conftest import create_test_study

    migrate(fresh_database_url)
    engine = make_engine(fresh_database_url)
    try:
        factory = make_sessionmaker(engine)
        slug = create_test_study(factory, "migrated", datasets=(("A", 6, 3),))
        for worker in ("W1", "W2", "W3"):
            with factory() as db:
                start_session(db, slug, SignUp(platform="mturk", worker_id=worker))
                db.commit()
        with engine.begin() as conn:
            # A row that cascades from its stimulus: a batch rebuild with foreign keys on
            # would delete it.
            conn.execute(text(
                "INSERT INTO stimulus_feature (stimulus_id, feature_version, \"values\","
                " computed_at) SELECT id, 'v-test', '[]', CURRENT_TIMESTAMP FROM stimulus"
            ))

        def snapshot(counter_sql: str) -> tuple[dict[int, int], int, int]:
            with engine.connect() as conn:
                counts = {int(k): int(n) for k, n in conn.execute(text(counter_sql))}
                trials = conn.execute(text("SELECT count(*) FROM trial")).scalar_one()
                features = conn.execute(text("SELECT count(*) FROM stimulus_feature")).scalar_one()
            return counts, int(trials), int(features)

        held = "SELECT stimulus_id, count(*) FROM trial WHERE kind = 'rating' GROUP BY stimulus_id"
        with engine.connect() as conn:
            expected = {int(k): int(n) for k, n in conn.execute(text(held))}
        at_head = snapshot("SELECT stimulus_id, n_allocated FROM stimulus_allocation")
        engine.dispose()

        downgrade(fresh_database_url, "0004")
        at_0004 = snapshot("SELECT id, n_allocated FROM stimulus")
        migrate(fresh_database_url)
        again = snapshot("SELECT stimulus_id, n_allocated FROM stimulus_allocation")
    finally:
        engine.dispose()
    held_counts = {k: n for k, n in at_head[0].items() if n}
    assert held_counts == expected and sum(expected.values()) == 9  # 3 participants x 3 gaits
    assert at_head == at_0004 == again
    assert at_head[1] > 0 and at_head[2] == 6
    assert _drift(fresh_database_url) == []


@pytest.mark.only_database("postgres")
def test_allocation_counters_are_raised_in_place_on_postgresql(fresh_database_url: str) -> None:
    """Revision 0006: no index holds ``n_allocated`` and the pages have room, so the sign-ups'
    raises are heap-only updates (no index entry written, none left dead). The counter is the
    transaction's own (``pg_stat_get_xact_tuples_hot_updated``); the test fails with revision
    0005's covering index, whose raises are never heap-only."""
    from sqlalchemy import text

    from service.db.engine import make_sessionmaker
    from service.studies.sessions import SignUp, start_session
    from tests.integration.conftest import create_test_study

    migrate(fresh_database_url)
    engine = make_engine(fresh_database_url)
    try:
        factory = make_sessionmaker(engine)
        slug = create_test_study(factory, "in-place", datasets=(("A", 40, 6),))
        with engine.connect() as conn:
            options = conn.execute(text(
                "SELECT reloptions FROM pg_class WHERE relname = 'stimulus_allocation'"
            )).scalar_one()
        assert options == ["fillfactor=50"]
        with factory() as db:
            for worker in ("W1", "W2", "W3"):
                start_session(db, slug, SignUp(platform="mturk", worker_id=worker))
                db.flush()
            updated, in_place = db.execute(text(
                "SELECT pg_stat_get_xact_tuples_updated(oid), "
                "pg_stat_get_xact_tuples_hot_updated(oid) "
                "FROM pg_class WHERE relname = 'stimulus_allocation'"
            )).one()
            db.commit()
    finally:
        engine.dispose()
    assert updated == 18  # three sign-ups x six gaits, each counter raised once
    assert in_place == updated
