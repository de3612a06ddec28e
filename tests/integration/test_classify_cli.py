"""``demeanor classify``: offline answers with the active model, JSON and CSV."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from service.cli import main
from service.config import get_settings
from service.core.gait.loading import load_gait
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.migrate import migrate
from service.db.repositories import models as model_rows
from service.modeling.serving import load_model_version
from tests.integration.ml_support import store_trained_model

WALKS = ("dataset-1_walk_proud_001.bvh", "dataset-1_walk_sad_001.bvh")


@pytest.fixture
def env_db(migrated_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", migrated_url)
    monkeypatch.setenv("DEMEANOR_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    yield migrated_url
    get_settings.cache_clear()


@pytest.fixture
def factory(env_db: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(env_db)
    yield make_sessionmaker(engine)
    engine.dispose()


def test_json_answers_equal_the_model_applied_directly(
    factory: sessionmaker[Session], shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    version_id = store_trained_model(factory, seed=11)
    files = [shared_data / "bandai_namco" / "dataset-1" / name for name in WALKS]
    assert main(["classify", *map(str, files), "--format", "json"]) == 0
    answers = json.loads(capsys.readouterr().out)
    with session_scope(factory, write=False) as session:
        model = load_model_version(model_rows.get_model_version(session, version_id))
    direct = model.classify([load_gait(file) for file in files])
    assert [a["file"] for a in answers] == [str(f) for f in files]
    for answer, expected in zip(answers, direct, strict=True):
        assert answer["model"]["id"] == version_id
        assert answer["level"] == expected["level"]
        assert answer["probabilities"] == pytest.approx(expected["probabilities"], rel=1e-12)
        assert answer["score"] == pytest.approx(expected["score"], rel=1e-12)


def test_csv_has_one_row_per_file(
    factory: sessionmaker[Session], shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    version_id = store_trained_model(factory, seed=12)
    folder = shared_data / "cmu_iclone"
    assert main(["classify", str(folder), "--format", "csv", "--drop-tpose"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == len(list(folder.glob("*.bvh")))
    assert list(rows[0]) == [
        "file",
        "level",
        "level3",
        "p_HS",
        "p_S",
        "p_N",
        "p_D",
        "p_HD",
        "score",
        "model_id",
    ]
    for row in rows:
        assert row["level"] in {"HS", "S", "N", "D", "HD"}
        assert sum(float(row[f"p_{k}"]) for k in ("HS", "S", "N", "D", "HD")) == pytest.approx(1)
        assert int(row["model_id"]) == version_id


def test_without_a_model_it_says_so(
    fresh_database_url: str,
    shared_data: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    migrate(fresh_database_url)
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", fresh_database_url)
    monkeypatch.setenv("DEMEANOR_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    try:
        bvh = shared_data / "bandai_namco" / "dataset-1" / WALKS[0]
        assert main(["classify", str(bvh)]) == 2
        assert "no classifier has been trained yet" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()
