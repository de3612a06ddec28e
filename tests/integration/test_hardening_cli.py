"""``demeanor import`` and ``serve`` hardening (QA report items 9 and 19), on both databases."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import func, select

from service.cli import main
from service.commands.serve import prepare_database, startup_lines
from service.config import Settings, get_settings
from service.db.engine import make_engine, make_sessionmaker
from service.db.models.study import Stimulus, Study


@pytest.fixture
def env_url(fresh_database_url: str, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", fresh_database_url)
    get_settings.cache_clear()
    yield fresh_database_url
    get_settings.cache_clear()


def _studies(url: str) -> dict[str, tuple[str, int]]:
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as db:
            rows = db.execute(
                select(Study.slug, Study.status, func.count(Stimulus.id))
                .outerjoin(Stimulus, Stimulus.study_id == Study.id)
                .group_by(Study.slug, Study.status)
            ).all()
            return {slug: (status, int(n)) for slug, status, n in rows}
    finally:
        engine.dispose()


def test_import_without_study_does_not_create_a_draft_demo(
    env_url: str, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gait = str(shared_data / "cmu_bvh11" / "131_01.bvh")
    assert main(["import", gait, "--dataset", "CMU"]) == 2
    err = capsys.readouterr().err
    assert "--study" in err and "'demo'" in err
    assert _studies(env_url) == {}


def test_import_without_study_adds_to_an_existing_demo(
    env_url: str, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = shared_data / "cmu_bvh11"
    assert main(["import", str(folder / "131_01.bvh"), "--dataset", "CMU", "--study", "demo",
                 "--subset-size", "1"]) == 0
    capsys.readouterr()
    assert main(["import", str(folder / "131_02.bvh"), "--dataset", "CMU"]) == 0
    assert "added 1 gaits to demo/CMU: 131_02" in capsys.readouterr().out
    assert _studies(env_url) == {"demo": ("draft", 2)}


def test_import_warns_when_the_dataset_has_fewer_gaits_than_the_subset(
    env_url: str, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = shared_data / "cmu_bvh11"
    assert main(["import", str(folder), "--dataset", "CMU", "--study", "few",
                 "--subset-size", "99"]) == 0
    err = capsys.readouterr().err
    assert "warning: dataset 'CMU' has 2 gaits but shows 99 per participant" in err
    # Imported all the same: a dataset can grow with later imports.
    assert _studies(env_url) == {"few": ("draft", 2)}
    assert main(["import", str(folder), "--dataset", "OK", "--study", "few2",
                 "--subset-size", "2"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_serve_prints_the_link_only_for_an_open_demo(
    env_url: str, shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = Settings(database_url=env_url, data_dir=tmp_path)
    prepare_database(settings, demo=False)  # what serve does first (--no-demo)
    missing = startup_lines(settings, "127.0.0.1", 8123)
    assert not any("/s/demo" in line for line in missing)
    assert any("there is no study 'demo'" in line for line in missing)
    gait = str(shared_data / "cmu_bvh11" / "131_01.bvh")
    assert main(["import", gait, "--dataset", "CMU", "--study", "demo",
                 "--subset-size", "1"]) == 0
    draft = startup_lines(settings, "127.0.0.1", 8123)
    assert not any("http://127.0.0.1:8123/s/demo" in line for line in draft)
    note = next(line for line in draft if line.startswith("participant link:"))
    assert "study 'demo' is draft" in note and "--study demo --open" in note
    assert any(line.endswith("http://127.0.0.1:8123/docs") for line in draft)
    gait2 = str(shared_data / "cmu_bvh11" / "131_02.bvh")
    assert main(["import", gait2, "--dataset", "CMU", "--study", "demo", "--open"]) == 0
    opened = startup_lines(settings, "127.0.0.1", 8123)
    assert "participant link:  http://127.0.0.1:8123/s/demo" in opened
