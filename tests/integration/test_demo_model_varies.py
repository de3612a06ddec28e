"""A model trained on a demo-like study answers differently for different gaits (QA item 1).

The demo recipe end to end: the demo's synthetic walkers (``service.demo.create_demo_study``,
fewer and shorter) seeded into a study, rated by the simulated crowd
(whose answers follow each walker's latent dominance, ``service.simulation.answer_model``), the
training use case, then the served model on recorded BVH walks and on synthetic ones. Before
the walkers varied in build, three shoulder features were constant up to 1e-13 degrees, the
min-max scaling divided by that, and every recorded walk got the same level and probabilities.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.core.classifier import range_warnings
from service.core.gait.features import FEATURE_NAMES, compute_features_many
from service.core.gait.loading import load_gait
from service.core.gait.synth import random_walker_params, synthesize_walk
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.repositories import models as model_rows
from service.demo import create_demo_study
from service.modeling.options import TrainingOptions
from service.modeling.serving import LoadedModel, load_model_version
from service.modeling.training import run_training
from service.web.app import create_app
from tests.integration.ml_support import live_server, run_simulated_crowd

# Every recorded walk of five datasets of the shared data (58 BVH files): capture rates of 30 to
# 120 fps and five different skeletons. The crowd's allocation is not seeded (its ties are
# broken at random and four participants run at once), so the model differs from run to run.
# Most trained models give the 58 walks two or more levels and a probability spread above 0.5
# (14 of 14 in one measurement), but a CI run on 21 December gave all 58 the level N, with
# probabilities that still differed: these walks lie outside the synthetic training population,
# where an RBF model's answers flatten towards its intercepts. So for them the test asks what
# the bug broke (answers that differ at all, features that do not extrapolate absurdly), and the
# synthetic walks, inside the population, must get two or more levels.
DATASETS = ("100style", "bandai_namco", "cmu_bvh11", "cmu_iclone", "pymo_demo")


def recorded_walks(shared_data: Path) -> list[Path]:
    return [path for name in DATASETS for path in sorted((shared_data / name).rglob("*.bvh"))]


@pytest.fixture(scope="module")
def factory(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated_url)
    yield make_sessionmaker(engine)
    engine.dispose()


@pytest.fixture(scope="module")
def demo_model(
    migrated_url: str,
    factory: sessionmaker[Session],
    tmp_path_factory: pytest.TempPathFactory,
) -> LoadedModel:
    """Train on a small demo-like study rated by the simulated crowd; the served model."""
    slug = f"demo-like-{secrets.token_hex(4)}"
    with session_scope(factory) as session:
        create_demo_study(
            session, slug=slug, seed=0, datasets=(("CMU", 18, 6), ("BML", 48, 12)), n_frames=150
        )
    settings = Settings(
        database_url=migrated_url,
        embedded_worker=False,
        data_dir=tmp_path_factory.mktemp("crowd"),
    )
    with live_server(create_app(settings)) as url:
        run_simulated_crowd(url, slug, participants=20, seed=2)
    report = run_training(
        factory, slug, options=TrainingOptions(repeats=2, analysis_splits=5, seed=0)
    )
    with session_scope(factory, write=False) as session:
        return load_model_version(model_rows.get_model_version(session, report.model_version_id))


def _answers_vary(answers: list[dict[str, object]]) -> tuple[set[str], float]:
    levels = {str(a["level"]) for a in answers}
    proba = np.array([[p for p in a["probabilities"].values()] for a in answers])  # type: ignore[attr-defined]
    return levels, float(np.ptp(proba, axis=0).max())


def test_recorded_walks_get_different_answers(demo_model: LoadedModel, shared_data: Path) -> None:
    gaits = [load_gait(path) for path in recorded_walks(shared_data)]
    answers = demo_model.classify(gaits)
    _, spread = _answers_vary(answers)
    # Not one probability vector and one score for all, as when every feature scaled to ~1e14
    # and every kernel value was 0 (identical to the last digit).
    assert spread > 1e-3, answers
    scores = [float(a["score"]) for a in answers]  # type: ignore[arg-type]
    assert np.ptp(scores) > 1e-3
    # The root cause, measured: no feature of a recorded walk scales beyond a few half-ranges
    # (it was ~4.7e14 for the shoulder angles).
    features = compute_features_many(gaits)
    extent = demo_model.level5.extrapolation(features)
    assert np.isfinite(extent).all() and extent.max() < 50.0
    warnings = range_warnings(demo_model.level5, features, FEATURE_NAMES)
    assert all(w.startswith("feature ") for gait in warnings for w in gait)


def test_synthetic_walks_get_different_answers(demo_model: LoadedModel) -> None:
    rng = np.random.default_rng(77)
    gaits = [
        synthesize_walk(random_walker_params(rng), n_frames=150, fps=fps, seed=k)
        for k, fps in enumerate([30.0, 60.0] * 5)
    ]
    answers = demo_model.classify(gaits)
    levels, spread = _answers_vary(answers)
    assert len(levels) >= 2, answers
    assert spread > 0.2, answers
    # Inside the training population nothing extrapolates far.
    extent = demo_model.level5.extrapolation(compute_features_many(gaits))
    assert extent.max() < 3.0


def test_demo_recipe_mixes_capture_rates_and_repeats_with_its_seed(
    factory: sessionmaker[Session],
) -> None:
    from sqlalchemy import select

    from service.db.models.study import Stimulus, Study

    def stimuli(slug: str) -> list[tuple[str, float, int, bytes]]:
        with session_scope(factory, write=False) as session:
            study_id = session.scalars(select(Study.id).where(Study.slug == slug)).one()
            rows = session.execute(
                select(Stimulus.gait_id, Stimulus.fps, Stimulus.n_frames, Stimulus.frames)
                .where(Stimulus.study_id == study_id)
                .order_by(Stimulus.gait_id)
            ).all()
        return [tuple(row) for row in rows]  # type: ignore[misc]

    slugs = [f"demo-recipe-{secrets.token_hex(4)}" for _ in range(3)]
    for slug, seed in zip(slugs, (5, 5, 6), strict=True):
        with session_scope(factory) as session:
            create_demo_study(session, slug=slug, seed=seed, datasets=(("X", 12, 4),), n_frames=40)
    first, again, other = (stimuli(slug) for slug in slugs)
    assert first == again
    assert [row[3] for row in first] != [row[3] for row in other]
    assert {row[1] for row in first} == {30.0, 60.0}
    assert {row[2] for row in first} == {40}
