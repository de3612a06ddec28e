"""Training: analysis -> labels -> features -> classifiers -> a stored, active model version."""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from huey import MemoryHuey
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.core.analysis import analyze, ratings_from_rows
from service.core.gait.features import FEATURE_NAMES, FEATURE_VERSION, features_from_frames
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.ml import Job, ModelVersion, StimulusFeature
from service.db.repositories import labels as label_rows
from service.db.repositories import models as model_rows
from service.db.repositories.exports import iter_response_rows
from service.errors import NotFound
from service.jobs.handlers import TRAIN
from service.jobs.system import JobSystem
from service.modeling.features import decode_frames
from service.modeling.options import TrainingOptions
from service.modeling.training import run_training
from service.web.app import create_app
from tests.integration.ml_support import live_server, run_simulated_crowd, seed_small_study


@pytest.fixture(scope="module")
def module_factory(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated_url)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.fixture(scope="module")
def rated_study(
    migrated_url: str,
    module_factory: sessionmaker[Session],
    tmp_path_factory: pytest.TempPathFactory,
) -> str:
    """A two-dataset study of synthetic walkers rated by 24 simulated participants."""
    import secrets

    slug = f"train-{secrets.token_hex(4)}"
    seed_small_study(module_factory, slug)
    settings = Settings(
        database_url=migrated_url,
        embedded_worker=False,
        data_dir=tmp_path_factory.mktemp("crowd"),
    )
    with live_server(create_app(settings)) as url:
        run_simulated_crowd(url, slug, participants=24, seed=1)
    return slug


def _count(factory: sessionmaker[Session], statement: Any) -> int:
    with session_scope(factory, write=False) as session:
        return int(session.scalar(statement) or 0)


def test_training_stores_labels_features_and_an_active_model(
    module_factory: sessionmaker[Session], rated_study: str
) -> None:
    factory = module_factory
    steps: list[tuple[float, str | None]] = []
    report = run_training(
        factory,
        rated_study,
        options=TrainingOptions(repeats=3, analysis_splits=5),
        progress=lambda fraction, message=None: steps.append((fraction, message)),
    )
    assert not report.reused
    fractions = [f for f, _ in steps]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert steps[-1][1] == f"model version {report.model_version_id} is active"

    with session_scope(factory, write=False) as session:
        assert model_rows.active_model_version_id(session) == report.model_version_id
        version = model_rows.get_model_version(session, report.model_version_id)
        study = label_rows.study_by_slug(session, rated_study)
        # Independent: the analysis of the same responses, computed here.
        expected = analyze(
            ratings_from_rows(iter_response_rows(session, rated_study)), splits=5, seed=0
        )
        labelled = label_rows.labelled_stimuli(session, version.label_source_run_id or -1)
        run = label_rows.get_analysis_run(session, version.label_source_run_id or -1)
        stimuli = label_rows.study_stimuli(session, study.id)
        cached = label_rows.cached_features(session, [s.id for s in stimuli], FEATURE_VERSION)

    assert run.study_id == study.id and run.n_gaits == expected.n_gaits
    assert {item.stimulus.gait_id: item.label.level5 for item in labelled} == {
        g.gait_id: g.level5 for g in expected.gaits
    }
    assert {item.stimulus.gait_id: item.label.r for item in labelled} == pytest.approx(
        {g.gait_id: g.r for g in expected.gaits}
    )
    assert version.training_gait_ids == [g.gait_id for g in expected.gaits]
    assert version.n_train == len(expected.gaits) == report.n_train
    assert version.feature_version == FEATURE_VERSION
    assert version.feature_names == list(FEATURE_NAMES)
    assert version.study_id == study.id
    assert version.accuracy5 == report.accuracy5 and 0.0 <= (version.accuracy5 or 0) <= 1
    metrics = version.metrics
    assert metrics["protocol"]["repeats"] == 3
    assert metrics["cv5"]["accuracy"] == version.accuracy5
    assert metrics["cv3"]["accuracy"] == version.accuracy3
    assert sum(metrics["datasets"].values()) == version.n_train
    # Two datasets: the paper's table with its transfer rows.
    names = [row["name"] for row in metrics["cross_dataset"]["rows"]]
    assert names == ["All", "BML", "BML->CMU"]
    # The feature cache holds exactly what the core computes from the stored frames.
    for stimulus in stimuli:
        if stimulus.gait_id in version.training_gait_ids:
            np.testing.assert_array_equal(
                cached[stimulus.id],
                features_from_frames(decode_frames(stimulus.frames), stimulus.fps),
            )


def test_a_train_job_runs_once_and_a_rerun_reuses_its_model(
    module_factory: sessionmaker[Session], rated_study: str
) -> None:
    factory = module_factory
    system = JobSystem(MemoryHuey("train-test", results=False), factory)
    job_id = system.submit(TRAIN, {"study": rated_study, "repeats": 2}, enqueue=False)
    assert system.run_now(job_id) == "succeeded"
    with session_scope(factory, write=False) as session:
        job = session.get_one(Job, job_id)
    assert job.result is not None and job.status == "succeeded"
    version_id = job.result["model_version_id"]
    # The same job run again (a re-delivered task after a crash past the commit): no new model.
    again = run_training(factory, rated_study, options=TrainingOptions(repeats=2), job_id=job_id)
    assert again.reused and again.model_version_id == version_id
    assert _count(factory, select(func.count()).where(ModelVersion.job_id == job_id)) == 1
    with session_scope(factory, write=False) as session:
        assert model_rows.active_model_version_id(session) == version_id
    # Features were cached once per stimulus and feature version, whatever the re-runs.
    assert (
        _count(
            factory,
            select(func.count(StimulusFeature.id))
            .group_by(StimulusFeature.stimulus_id, StimulusFeature.feature_version)
            .having(func.count(StimulusFeature.id) > 1),
        )
        == 0
    )


def test_training_errors_name_the_problem(
    module_factory: sessionmaker[Session], unique_slug: Any
) -> None:
    with pytest.raises(NotFound, match="study 'no-such-study' does not exist"):
        run_training(module_factory, "no-such-study")
    slug = unique_slug("unrated")
    seed_small_study(module_factory, slug, datasets=(("CMU", 3, 2),))
    with pytest.raises(ValueError, match=f"study '{slug}' has no answers yet"):
        run_training(module_factory, slug)
    system = JobSystem(MemoryHuey("err", results=False), module_factory)
    job_id = system.submit(TRAIN, {"study": slug, "repeats": 2}, enqueue=False)
    assert system.run_now(job_id) == "failed"
    with session_scope(module_factory, write=False) as session:
        job = session.get_one(Job, job_id)
    assert job.error == f"study '{slug}' has no answers yet; collect ratings before training"


def test_options_are_validated() -> None:
    with pytest.raises(ValueError, match="repeats is 0; expected a positive integer"):
        TrainingOptions(repeats=0)
    with pytest.raises(ValueError, match="weights is 'median'"):
        TrainingOptions(weights="median")
    assert TrainingOptions.from_params({"study": "x", "repeats": 7}).repeats == 7


def test_cli_train_shows_progress_and_activates(
    migrated_url: str,
    module_factory: sessionmaker[Session],
    rated_study: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from service.cli import main
    from service.config import get_settings

    monkeypatch.setenv("DEMEANOR_DATABASE_URL", migrated_url)
    monkeypatch.setenv("DEMEANOR_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    try:
        assert main(["train", "--study", rated_study, "--repeats", "2"]) == 0
        out, err = capsys.readouterr()
        with session_scope(module_factory, write=False) as session:
            active = model_rows.active_model_version_id(session)
        assert f"model version {active} is active" in out
        assert err.splitlines()[-1] == "[100%] done"  # one line per message (not a terminal)
        assert (tmp_path / "demeanor-queue.db").is_file()  # the job was enqueued durably too

        assert main(["export", "labels", "--study", rated_study]) == 0
        labels_csv = capsys.readouterr().out
        header, *rows = labels_csv.strip().splitlines()
        assert header == (
            "gait_id,dataset,n_raters,mean_submissive,mean_withdrawn,mean_dominant,"
            "mean_confident,score,r,level5,level3"
        )
        with session_scope(module_factory, write=False) as session:
            version = model_rows.get_model_version(session, active or -1)
        assert [row.split(",")[0] for row in rows] == sorted(version.training_gait_ids)

        assert main(["export", "features", "--study", rated_study]) == 0
        features_csv = capsys.readouterr().out
        lines = features_csv.strip().splitlines()
        assert lines[0] == ",".join(["gait_id", "dataset", *FEATURE_NAMES])
        assert len(lines) == 1 + 36
        first = np.loadtxt(io.StringIO(lines[1]), delimiter=",", usecols=range(2, 31))
        assert np.isfinite(first).all()

        assert main(["train", "--study", "no-such-study"]) == 2
        assert "study 'no-such-study' does not exist" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_on_a_terminal_and_in_a_log() -> None:
    from service.commands.train import ProgressBar

    log = io.StringIO()
    bar = ProgressBar(log)
    for fraction, message in [
        (0, "a"),
        (0.05, "a"),
        (0.12, "a"),
        (0.15, "b"),
        (0.5, "b"),
        (1, "c"),
    ]:
        bar.update(fraction, message)
    bar.close()
    assert log.getvalue().splitlines() == [
        "[  0%] a",
        "[ 12%] a",
        "[ 15%] b",
        "[ 50%] b",
        "[100%] c",
    ]

    tty = _Tty()
    bar = ProgressBar(tty, width=10)
    bar.update(0.5, "half")
    bar.update(0.5, "half")  # unchanged: nothing written
    bar.close()
    assert tty.getvalue() == "\r[#####.....]  50%  " + "half".ljust(60) + "\n"


def test_web_exports_of_labels_and_features_need_a_token(
    migrated_url: str,
    module_factory: sessionmaker[Session],
    rated_study: str,
    tmp_path: Path,
) -> None:
    import secrets

    from fastapi.testclient import TestClient

    from service.accounts import create_user, issue_token

    run_training(module_factory, rated_study, options=TrainingOptions(repeats=2))
    email = f"g-{secrets.token_hex(4)}@example.org"
    with session_scope(module_factory) as session:
        create_user(session, email, "a long enough passphrase 42")
        token = issue_token(session, email).token
    settings = Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
    with TestClient(create_app(settings)) as client:
        url = f"/api/v1/studies/{rated_study}/export/labels.csv"
        assert client.get(url).status_code in (401, 403)
        auth = {"Authorization": f"Bearer {token}"}
        labels = client.get(url, headers=auth)
        assert labels.status_code == 200, labels.text
        header, *rows = labels.text.strip().splitlines()
        assert header.startswith("gait_id,dataset,n_raters,mean_submissive")
        assert len(rows) == 36
        features = client.get(f"/api/v1/studies/{rated_study}/export/features.csv", headers=auth)
        assert features.status_code == 200
        assert features.text.splitlines()[0] == ",".join(["gait_id", "dataset", *FEATURE_NAMES])


def test_cli_train_detach_only_enqueues(
    migrated_url: str,
    module_factory: sessionmaker[Session],
    rated_study: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from huey import SqliteHuey

    from service.cli import main
    from service.config import get_settings

    monkeypatch.setenv("DEMEANOR_DATABASE_URL", migrated_url)
    monkeypatch.setenv("DEMEANOR_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    try:
        assert main(["train", "--study", rated_study, "--repeats", "2", "--detach"]) == 0
        job_id = int(capsys.readouterr().out.strip())
    finally:
        get_settings.cache_clear()
    with session_scope(module_factory, write=False) as session:
        job = session.get_one(Job, job_id)
    assert (job.status, job.params) == ("queued", {"study": rated_study, "repeats": 2, "seed": 0})
    queue = SqliteHuey("demeanor", filename=str(tmp_path / "demeanor-queue.db"), results=False)
    assert queue.pending_count() == 1  # waiting for a worker
    queue.storage.close()


def test_a_gait_nobody_rated_is_listed_in_the_stored_run(
    migrated_url: str,
    module_factory: sessionmaker[Session],
    unique_slug: Any,
    tmp_path: Path,
) -> None:
    """Gaits imported after the crowd rated the study are named in the run's warnings and
    excluded gaits (and in the model's metrics), not silently missing from the labels."""
    from service.core.gait.synth import random_walker_params, synthesize_walk
    from service.studies.setup import add_gaits

    slug = unique_slug("late-gaits")
    seed_small_study(module_factory, slug, datasets=(("CMU", 8, 4), ("BML", 10, 5)), seed=3)
    settings = Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
    with live_server(create_app(settings)) as url:
        run_simulated_crowd(url, slug, participants=12, seed=2)
    rng = np.random.default_rng(5)
    late = ["BML_late_1", "BML_late_2", "CMU_late_1"]
    with session_scope(module_factory) as session:
        for gait_id in late:
            walk = synthesize_walk(random_walker_params(rng), n_frames=60, fps=30.0, seed=9)
            add_gaits(session, slug, gait_id.split("_")[0], [(gait_id, walk)])

    report = run_training(
        module_factory, slug, options=TrainingOptions(repeats=2, analysis_splits=3)
    )
    with session_scope(module_factory, write=False) as session:
        run = label_rows.get_analysis_run(session, report.analysis_run_id or -1)
        version = model_rows.get_model_version(session, report.model_version_id)
        labelled = label_rows.labelled_stimuli(session, run.id)
    assert set(late) <= set(run.result["excluded_gaits"])
    warning = next(w for w in run.result["warnings"] if "have no ratings at all" in w)
    assert warning.startswith("3 of the study's 21 gaits have no ratings at all")
    assert "per dataset 'BML': 2, 'CMU': 1" in warning
    assert all(repr(gait_id) in warning for gait_id in late)
    assert warning in version.metrics["analysis"]["warnings"]
    assert not set(late) & {item.stimulus.gait_id for item in labelled}
    assert not set(late) & set(version.training_gait_ids)
    assert version.n_train == run.result["n_gaits"] == 18
