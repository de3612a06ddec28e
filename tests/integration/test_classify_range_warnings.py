"""The /classify answer (and ``demeanor classify``) names the features of a gait that lie far
outside the model's training range, checked against the training features' min and max."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from service.cli import main
from service.config import Settings, get_settings
from service.core.gait.features import FEATURE_NAMES, compute_features
from service.core.gait.gait import Gait
from service.core.gait.synth import random_walker_params, synthesize_walk
from service.web.app import create_app
from tests.integration.ml_support import store_trained_model, synthetic_training_set

TRAINING_SEED = 0


@pytest.fixture
def served(
    migrated_url: str, tmp_path: Path, factory: sessionmaker[Session]
) -> Iterator[TestClient]:
    store_trained_model(factory, seed=TRAINING_SEED)
    settings = Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
    with TestClient(create_app(settings)) as client:
        yield client


def _training_walk() -> Gait:
    """The first walk of ``synthetic_training_set(seed=0)``, rebuilt the same way."""
    rng = np.random.default_rng(TRAINING_SEED)
    return synthesize_walk(random_walker_params(rng), n_frames=90, fps=30.0, seed=0)


def _giant(gait: Gait) -> Gait:
    """The same walk three times as large: lengths, speeds, accelerations and jerks triple."""
    return Gait(frames=gait.frames * 3.0, fps=gait.fps, source="giant")


def _body(gait: Gait) -> dict[str, Any]:
    return {"fps": gait.fps, "joints": gait.frames.tolist()}


def _expected_flags(gait: Gait) -> list[str]:
    """By hand: x' = 2 (x - min) / (max - min) - 1 over the training features; |x'| > 1.5."""
    training, _ = synthetic_training_set(seed=TRAINING_SEED)
    low, high = training.min(axis=0), training.max(axis=0)
    assert (high - low > 1e-6 * np.maximum(1.0, np.abs(high))).all()  # no near-constant one
    x = compute_features(gait)
    scaled = 2.0 * (x - low) / (high - low) - 1.0
    order = np.argsort(-np.abs(scaled), kind="stable")
    return [FEATURE_NAMES[j] for j in order if abs(scaled[j]) > 1.5]


def _named(warnings: list[str]) -> list[str]:
    return [w.split(" ")[1] for w in warnings]


def test_a_training_gait_has_no_warnings(served: TestClient) -> None:
    response = served.post("/classify", json=_body(_training_walk()))
    assert response.status_code == 200, response.text
    assert response.json()["warnings"] == []


def test_a_giant_walker_is_classified_with_its_out_of_range_features_named(
    served: TestClient,
) -> None:
    giant = _giant(_training_walk())
    expected = _expected_flags(giant)
    # The box volume grows 27-fold, far outside; angles do not change with size.
    assert expected[0] == "volume"
    assert not [name for name in expected if name.startswith("angle_")]
    response = served.post("/classify", json=_body(giant))
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["level"] in {"HS", "S", "N", "D", "HD"}
    assert _named(answer["warnings"]) == expected
    training, _ = synthetic_training_set(seed=TRAINING_SEED)
    j = FEATURE_NAMES.index(expected[0])
    value = compute_features(giant)[j]
    low, high = training[:, j].min(), training[:, j].max()
    assert answer["warnings"][0].startswith(
        f"feature {expected[0]} = {value:.4g} is outside the training range "
        f"[{low:.4g}, {high:.4g}] (scaled {2 * (value - low) / (high - low) - 1:+.2f}"
    )


def test_a_batch_warns_per_gait(served: TestClient) -> None:
    walk = _training_walk()
    response = served.post("/classify", json={"gaits": [_body(walk), _body(_giant(walk))]})
    assert response.status_code == 200, response.text
    first, second = response.json()["results"]
    assert first["warnings"] == []
    assert _named(second["warnings"]) == _expected_flags(_giant(walk))


def test_the_cli_carries_the_same_warnings(
    served: TestClient,
    migrated_url: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    giant = _giant(_training_walk())
    web = served.post("/classify", json=_body(giant)).json()["warnings"]
    path = tmp_path / "giant.json"
    path.write_text(json.dumps(_body(giant)))
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", migrated_url)
    monkeypatch.setenv("DEMEANOR_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    try:
        assert main(["classify", str(path)]) == 0
        answers = json.loads(capsys.readouterr().out)
        assert answers[0]["warnings"] == web
        assert main(["classify", str(path), "--format", "csv"]) == 0
        captured = capsys.readouterr()
    finally:
        get_settings.cache_clear()
    assert "warnings" not in captured.out.splitlines()[0]
    assert captured.err.splitlines()[-len(web) :] == [
        f"demeanor classify: warning: {path}: {w}" for w in web
    ]
