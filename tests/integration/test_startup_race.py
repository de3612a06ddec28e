"""Replicas starting together on one database: one migrates, at most one seeds, none fails."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from sqlalchemy import func, select

from service.commands.serve import prepare_database
from service.config import Settings
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.study import Study


def test_three_replicas_preparing_one_fresh_database_seed_the_demo_once(
    fresh_database_url: str, tmp_path: Path
) -> None:
    settings = Settings(database_url=fresh_database_url, data_dir=tmp_path)
    with ThreadPoolExecutor(max_workers=3) as pool:
        seeded = list(pool.map(lambda _: prepare_database(settings, demo=True), range(3)))

    assert sorted(seeded) == [False, False, True]
    engine = make_engine(fresh_database_url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            assert session.scalar(select(func.count()).select_from(Study)) == 1
    finally:
        engine.dispose()
