"""GET /api/v1/characters: Algorithm 1 over the labels of the active model (or a study)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.db.engine import session_scope
from service.db.repositories import labels as label_rows
from service.db.repositories import models as model_rows
from service.modeling.features import decode_frames
from service.web.app import create_app
from tests.integration.ml_support import seed_small_study, store_trained_model

# Six gaits, no HD: two HS, one each of S, N, D.
LEVELS = ("HS", "S", "N", "D", "HS", "S")


def _label(level: str, r: float) -> dict[str, Any]:
    means = {"submissive": 3.0, "withdrawn": 3.0, "dominant": 3.0, "confident": 3.0}
    level3 = {"HS": "S", "S": "S", "N": "N", "D": "D", "HD": "D"}[level]
    return {"n_raters": 4, "means": means, "score": r, "r": r, "level5": level, "level3": level3}


@pytest.fixture
def labelled(factory: sessionmaker[Session], unique_slug: Any) -> dict[str, Any]:
    """A study whose six gaits carry known labels, the label source of the active model."""
    slug = unique_slug("characters")
    seed_small_study(factory, slug, datasets=(("CMU", len(LEVELS), 2),), n_frames=60)
    version_id = store_trained_model(factory, seed=21)
    with session_scope(factory) as session:
        study = label_rows.study_by_slug(session, slug)
        stimuli = label_rows.study_stimuli(session, study.id)
        run = label_rows.add_analysis_run(
            session,
            study_id=study.id,
            job_id=None,
            params={},
            result={"n_gaits": len(LEVELS), "n_participants": 4, "n_ratings": 96},
        )
        label_rows.add_gait_labels(
            session,
            run.id,
            [
                (s.id, _label(level, -0.9 + 0.3 * i))
                for i, (s, level) in enumerate(zip(stimuli, LEVELS, strict=True))
            ],
        )
        model_rows.get_model_version(session, version_id).label_source_run_id = run.id
    frames = {s.gait_id: decode_frames(s.frames) for s in stimuli}
    return {
        "slug": slug,
        "run_id": run.id,
        "version_id": version_id,
        "frames": frames,
        "levels": {s.gait_id: level for s, level in zip(stimuli, LEVELS, strict=True)},
    }


@pytest.fixture
def client(migrated_url: str, tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
    with TestClient(create_app(settings)) as test_client:
        yield test_client


def _speed(frames: np.ndarray, fps: float) -> float:
    root = frames[:, 0]
    return float(np.hypot(*(root[-1] - root[0])[[0, 2]]) * fps / (len(frames) - 1))


def test_chosen_gait_has_the_level_and_its_frames(
    client: TestClient, labelled: dict[str, Any]
) -> None:
    response = client.get("/api/v1/characters", params={"level": "HS", "seed": 3})
    assert response.status_code == 200, response.text
    body = response.json()
    assert labelled["levels"][body["gait_id"]] == "HS"
    assert (body["level"], body["level3"], body["study"]) == ("HS", "S", labelled["slug"])
    assert body["analysis_run_id"] == labelled["run_id"]
    assert body["model_version_id"] == labelled["version_id"]
    frames = labelled["frames"][body["gait_id"]]
    np.testing.assert_array_equal(np.array(body["frames"]), frames)
    assert (body["fps"], body["n_frames"]) == (30.0, 60)
    assert body["walking_speed"] == pytest.approx(_speed(frames, 30.0), rel=1e-12)
    # Seeded: the same seed gives the same gait; over seeds both HS gaits come up.
    again = client.get("/api/v1/characters", params={"level": "HS", "seed": 3}).json()
    assert again["gait_id"] == body["gait_id"]
    chosen = {
        client.get("/api/v1/characters", params={"level": "HS", "seed": s}).json()["gait_id"]
        for s in range(12)
    }
    assert chosen == {g for g, level in labelled["levels"].items() if level == "HS"}


def test_speed_limit_and_missing_levels_answer_404_with_a_reason(
    client: TestClient, labelled: dict[str, Any]
) -> None:
    slowest = min(
        _speed(labelled["frames"][g], 30.0) for g, lv in labelled["levels"].items() if lv == "S"
    )
    too_slow = client.get("/api/v1/characters", params={"level": "S", "max_speed": slowest / 2})
    assert too_slow.status_code == 404
    assert "none of the 2 gaits labelled S meets walking speed <=" in too_slow.json()["detail"]
    fast_enough = client.get("/api/v1/characters", params={"level": "S", "max_speed": slowest})
    assert fast_enough.status_code == 200
    assert _speed(np.array(fast_enough.json()["frames"]), 30.0) <= slowest + 1e-12

    absent = client.get("/api/v1/characters", params={"level": "HD"})
    assert absent.status_code == 404
    assert absent.json()["detail"] == (
        f"no gait is labelled HD in analysis run {labelled['run_id']} "
        "(6 labelled gaits; levels present: HS: 2, S: 2, N: 1, D: 1)"
    )


def test_study_parameter_and_bad_queries(client: TestClient, labelled: dict[str, Any]) -> None:
    by_study = client.get("/api/v1/characters", params={"level": "N", "study": labelled["slug"]})
    assert by_study.status_code == 200
    assert labelled["levels"][by_study.json()["gait_id"]] == "N"
    assert by_study.json()["model_version_id"] is None
    unknown = client.get("/api/v1/characters", params={"level": "N", "study": "no-such-study"})
    assert unknown.status_code == 404
    assert "study 'no-such-study' does not exist" in unknown.json()["detail"]
    assert client.get("/api/v1/characters", params={"level": "XX"}).status_code == 422
    assert (
        client.get("/api/v1/characters", params={"level": "N", "max_speed": -1}).status_code == 422
    )
    assert client.get("/api/v1/characters").status_code == 422


def test_a_study_without_labels_answers_404(
    client: TestClient, factory: sessionmaker[Session], unique_slug: Any
) -> None:
    slug = unique_slug("unlabelled")
    seed_small_study(factory, slug, datasets=(("CMU", 2, 1),), n_frames=30)
    response = client.get("/api/v1/characters", params={"level": "N", "study": slug})
    assert response.status_code == 404
    assert f"study '{slug}' has no labelled gaits yet" in response.json()["detail"]


@pytest.mark.parametrize(
    ("params", "parameter", "reason"),
    [
        ({"max_speed": "inf"}, "query.max_speed", "finite number"),
        ({"max_speed": "-inf"}, "query.max_speed", "finite number"),
        ({"max_speed": "1e309"}, "query.max_speed", "finite number"),
        ({"max_speed": "nan"}, "query.max_speed", "finite number"),
        ({"max_speed": "-0.5"}, "query.max_speed", "greater than or equal to 0"),
        ({"seed": "-1"}, "query.seed", "greater than or equal to 0"),
        ({"seed": str(2**53 + 1)}, "query.seed", "less than or equal to 9007199254740992"),
        ({"seed": "1.5"}, "query.seed", "integer"),
    ],
)
def test_bad_speed_or_seed_answers_422_naming_the_parameter(
    client: TestClient,
    labelled: dict[str, Any],
    params: dict[str, str],
    parameter: str,
    reason: str,
) -> None:
    response = client.get("/api/v1/characters", params={"level": "D", **params})
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert isinstance(detail, str)
    assert detail.startswith(parameter), detail
    assert reason in detail, detail


def test_the_largest_seed_and_a_zero_speed_limit_are_accepted(
    client: TestClient, labelled: dict[str, Any]
) -> None:
    largest = client.get("/api/v1/characters", params={"level": "HS", "seed": 2**53})
    assert largest.status_code == 200, largest.text
    assert labelled["levels"][largest.json()["gait_id"]] == "HS"
    # Zero is a valid limit: no synthetic walker stands still, so it answers 404, not 422.
    standing = client.get("/api/v1/characters", params={"level": "HS", "max_speed": 0})
    assert standing.status_code == 404, standing.text


def test_the_cores_value_error_is_a_422(
    client: TestClient, labelled: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The core's own ValueError (which the query rules now keep out) still answers 422: the
    route's limit reaches Algorithm 1 as infinity, and its real check rejects it."""
    from service.core.characters import choose_character_gait

    def with_infinite_limit(candidates: Any, level: str, **kwargs: Any) -> Any:
        return choose_character_gait(
            candidates, level, max_speed=float("inf"), seed=kwargs.get("seed")
        )

    monkeypatch.setattr("service.modeling.characters.choose_character_gait", with_infinite_limit)
    response = client.get("/api/v1/characters", params={"level": "D", "max_speed": 1.0})
    assert response.status_code == 422
    assert response.json() == {
        "detail": "query: max_speed is inf; expected a finite number >= 0 (m/s)"
    }
