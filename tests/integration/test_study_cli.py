"""``demeanor import`` with real BVH files and ``demeanor serve``'s database preparation."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from service.cli import main
from service.commands.serve import demo_exists, prepare_database, urls
from service.config import Settings, get_settings
from service.core.gait.loading import load_gait
from service.db.engine import make_engine, make_sessionmaker
from service.db.models.study import Dataset, Stimulus, Study
from service.db.repositories.study import frames_from_bytes
from service.demo import DEMO_DATASETS, seed_demo


@pytest.fixture
def env_url(fresh_database_url: str, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", fresh_database_url)
    get_settings.cache_clear()
    yield fresh_database_url
    get_settings.cache_clear()


def test_import_adds_bvh_gaits_and_refuses_duplicates(
    env_url: str, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = shared_data / "cmu_bvh11"
    code = main(["import", str(folder), "--dataset", "CMU", "--study", "walks",
                 "--subset-size", "1", "--open"])
    assert code == 0, capsys.readouterr().err
    captured = capsys.readouterr()
    assert "added 2 gaits to walks/CMU: 131_01, 131_02" in captured.out
    assert "created study 'walks'" in captured.err
    engine = make_engine(env_url)
    try:
        with make_sessionmaker(engine)() as db:
            study = db.scalars(select(Study).where(Study.slug == "walks")).one()
            assert study.status == "open"
            dataset = db.scalars(select(Dataset).where(Dataset.study_id == study.id)).one()
            assert (dataset.name, dataset.subset_size) == ("CMU", 1)
            stored = db.scalars(
                select(Stimulus).where(Stimulus.gait_id == "131_01")
            ).one()
            # The stored frames are exactly what the gait core loads from the file.
            expected = load_gait(folder / "131_01.bvh")
            np.testing.assert_array_equal(frames_from_bytes(stored.frames), expected.frames)
            assert stored.fps == expected.fps and stored.n_frames == expected.n_frames
            assert stored.meta["skeleton"] == expected.metadata["skeleton"]
        assert main(["import", str(folder / "131_01.bvh"), "--dataset", "CMU",
                     "--study", "walks"]) == 2
        assert "already has gaits ['131_01']" in capsys.readouterr().err
        with make_sessionmaker(engine)() as db:
            assert db.scalar(select(func.count()).select_from(Stimulus)) == 2
    finally:
        engine.dispose()


def test_import_names_a_missing_path(env_url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["import", "/no/such/walks", "--dataset", "X"]) == 2
    assert "/no/such/walks" in capsys.readouterr().err


def test_prepare_database_seeds_the_demo_once(fresh_database_url: str, tmp_path: Path) -> None:
    settings = Settings(database_url=fresh_database_url, data_dir=tmp_path)
    assert prepare_database(settings, demo=True) is True
    assert prepare_database(settings, demo=True) is False
    assert demo_exists(settings)
    engine = make_engine(fresh_database_url)
    try:
        with make_sessionmaker(engine)() as db:
            study = db.scalars(select(Study).where(Study.slug == "demo")).one()
            assert study.status == "open" and len(study.attention_checks) == 1
            sizes = dict(
                db.execute(
                    select(Dataset.name, func.count(Stimulus.id))
                    .join(Stimulus, Stimulus.dataset_id == Dataset.id)
                    .group_by(Dataset.name)
                ).all()
            )
            assert sizes == {name: n for name, n, _k in DEMO_DATASETS}
            subsets = dict(db.execute(select(Dataset.name, Dataset.subset_size)).all())
            assert subsets == {name: k for name, _n, k in DEMO_DATASETS}
            frames = db.scalars(select(Stimulus.n_frames).distinct()).all()
            assert frames == [300]
    finally:
        engine.dispose()


def test_no_demo_leaves_an_empty_database_empty(fresh_database_url: str, tmp_path: Path) -> None:
    settings = Settings(database_url=fresh_database_url, data_dir=tmp_path)
    assert prepare_database(settings, demo=False) is False
    assert not demo_exists(settings)
    engine = make_engine(fresh_database_url)
    try:
        with make_sessionmaker(engine)() as db:
            assert db.scalar(select(func.count()).select_from(Study)) == 0
            # seed_demo itself is deterministic in its seed: the same walkers every time.
            assert seed_demo(db, datasets=(("X", 2, 1),), n_frames=40) is not None
            first = db.scalars(select(Stimulus.frames).order_by(Stimulus.id)).first()
            db.rollback()
            seed_demo(db, datasets=(("X", 2, 1),), n_frames=40)
            again = db.scalars(select(Stimulus.frames).order_by(Stimulus.id)).first()
            assert first == again
            db.rollback()
    finally:
        engine.dispose()


def test_serve_prints_study_dashboard_and_docs_urls(tmp_path: Path) -> None:
    settings = Settings(database_url="sqlite://", data_dir=tmp_path)
    assert urls(settings, "0.0.0.0", 8123) == {
        "study": "http://127.0.0.1:8123/s/demo",
        "dashboard": "http://127.0.0.1:8123/admin",
        "docs": "http://127.0.0.1:8123/docs",
    }
    public = Settings(database_url="sqlite://", data_dir=tmp_path,
                      public_base_url="https://study.example.org/")
    assert urls(public, "127.0.0.1", 80)["study"] == "https://study.example.org/s/demo"


def test_serve_refuses_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--workers", "0"]) == 2
    assert "--workers is 0" in capsys.readouterr().err




def test_import_warns_of_a_calibration_pose_and_drops_it_on_request(
    env_url: str, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """cc_iclone 07_04 begins with a T-pose placed about 2 m from the walk (shared/data README)."""
    clip = shared_data / "cmu_iclone" / "007_04.bvh"
    assert main(["import", str(clip), "--dataset", "CMU", "--study", "kept"]) == 0
    assert "look like a calibration pose" in capsys.readouterr().err
    assert main(["import", str(clip), "--dataset", "CMU", "--study", "dropped",
                 "--drop-tpose"]) == 0
    assert "calibration pose" not in capsys.readouterr().err
    engine = make_engine(env_url)
    try:
        with make_sessionmaker(engine)() as session:
            counts = dict(
                session.execute(
                    select(Study.slug, Stimulus.n_frames)
                    .join(Dataset, Dataset.study_id == Study.id)
                    .join(Stimulus, Stimulus.dataset_id == Dataset.id)
                ).all()
            )
    finally:
        engine.dispose()
    assert counts["dropped"] == counts["kept"] - 1
