"""POST /classify against a stored model: answers, every malformed case, 413, 503, refresh."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.core.gait import JOINT_NAMES
from service.core.gait.features import compute_features_many
from service.db.engine import session_scope
from service.db.migrate import migrate
from service.db.repositories import models as model_rows
from service.modeling.gait_payload import parse_classify_body
from service.modeling.serving import load_model_version
from service.web.app import create_app
from tests.integration.ml_support import gait_body, store_trained_model

LEVELS5 = {"HS", "S", "N", "D", "HD"}


@pytest.fixture
def model_id(factory: sessionmaker[Session]) -> int:
    return store_trained_model(factory)


@pytest.fixture
def served(migrated_url: str, tmp_path: Path, model_id: int) -> Iterator[TestClient]:
    settings = Settings(
        database_url=migrated_url,
        embedded_worker=False,
        data_dir=tmp_path,
        model_refresh_s=0,
        max_body_bytes=2_000_000,
    )
    with TestClient(create_app(settings)) as client:
        yield client


def test_answer_has_the_interface_shape_and_matches_the_model(
    served: TestClient, factory: sessionmaker[Session], model_id: int
) -> None:
    body = gait_body(seed=3)
    response = served.post("/classify", json=body)
    assert response.status_code == 200, response.text
    answer = response.json()
    # INTERFACES.md's answer, plus the additive range warnings (a list of strings).
    assert set(answer) == {"level", "level3", "probabilities", "score", "model", "warnings"}
    assert isinstance(answer["warnings"], list)
    assert answer["level"] in LEVELS5 and answer["level3"] in {"S", "N", "D"}
    assert list(answer["probabilities"]) == ["HS", "S", "N", "D", "HD"]
    assert sum(answer["probabilities"].values()) == pytest.approx(1.0)
    assert -1.0 <= answer["score"] <= 1.0
    assert answer["model"]["id"] == model_id
    assert answer["model"]["accuracy3"] == 0.5 and answer["model"]["accuracy5"] == 0.25
    # Independent check: the stored estimator applied to the features gives the same level.
    with session_scope(factory, write=False) as session:
        loaded = load_model_version(model_rows.get_model_version(session, model_id))
    features = compute_features_many(parse_classify_body(orjson.dumps(body)).gaits)
    assert answer["level"] == str(loaded.level5.predict(features)[0])
    np.testing.assert_allclose(
        [answer["probabilities"][k] for k in map(str, loaded.level5.classes_)],
        loaded.level5.predict_proba(features)[0],
        rtol=1e-12,
    )
    assert served.post("/api/v1/classify", json=body).json() == answer


def test_joint_names_and_units_give_the_same_answer(served: TestClient) -> None:
    body = gait_body(seed=4)
    frames = np.array(body["joints"])
    order = np.random.default_rng(0).permutation(16)
    shuffled = {
        "fps": body["fps"],
        # quarter metres: a power of two, so the conversion is exact and the answers equal
        "joints": (frames[:, order] * 4).tolist(),
        "joint_names": [JOINT_NAMES[k] for k in order],
        "units": 0.25,
    }
    plain = served.post("/classify", json=body).json()
    other = served.post("/classify", json=shuffled).json()
    assert other == plain


def test_batch_answers_each_gait_in_order(served: TestClient) -> None:
    bodies = [gait_body(seed=s) for s in (5, 6, 7)]
    singles = [served.post("/classify", json=b).json() for b in bodies]
    batch = served.post(
        "/classify", json={"gaits": [{**b, "id": f"g{i}"} for i, b in enumerate(bodies)]}
    )
    assert batch.status_code == 200, batch.text
    results = batch.json()["results"]
    assert [r["id"] for r in results] == ["g0", "g1", "g2"]
    assert [r["level"] for r in results] == [s["level"] for s in singles]
    assert [r["score"] for r in results] == pytest.approx([s["score"] for s in singles])
    assert batch.json()["model"] == singles[0]["model"]


def _joints(n: int = 20) -> list[Any]:
    return gait_body(n_frames=n)["joints"]


MALFORMED: dict[str, tuple[bytes, str]] = {
    "not JSON": (b"{fps: 30,", "not valid JSON"),
    "missing fps": (orjson.dumps({"joints": _joints()}), "fps is missing"),
    "missing joints": (orjson.dumps({"fps": 30}), "joints is missing"),
    "wrong shape": (
        orjson.dumps({"fps": 30, "joints": [[p[:2] for p in f] for f in _joints()]}),
        "joints has shape (20, 16, 2); expected (frames, 16, 3)",
    ),
    "non-finite number": (
        orjson.dumps({"fps": 30, "joints": _joints()}).replace(b"]]]", b"]],[[1e999]]]", 1),
        "not valid JSON",
    ),
    "too few frames": (
        orjson.dumps({"fps": 30, "joints": _joints()[:1]}),
        "1 frame(s); expected at least 2",
    ),
    "fps out of range": (
        orjson.dumps({"fps": 5000, "joints": _joints()}),
        "fps is 5000.0; expected a finite number between 1 and 1000",
    ),
    "bool instead of number": (
        orjson.dumps({"fps": 30, "joints": [[[True, 0, 0]] * 16] * 3}),
        "joints[0][0][0] (root x) is true (a JSON boolean); expected a number",
    ),
    "wrong joint_names": (
        orjson.dumps({"fps": 30, "joints": _joints(), "joint_names": ["hips", *JOINT_NAMES[1:]]}),
        "joint_names has unknown name(s) ['hips']",
    ),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_each_malformed_gait_answers_422_naming_the_problem(served: TestClient, case: str) -> None:
    body, expected = MALFORMED[case]
    response = served.post("/classify", content=body, headers={"content-type": "application/json"})
    assert response.status_code == 422
    assert expected in response.json()["detail"]


def test_coordinates_too_large_for_the_features_answer_422(served: TestClient) -> None:
    body = gait_body(n_frames=20)
    huge = {"fps": 30, "joints": (np.array(body["joints"]) * 1e200).tolist()}
    response = served.post("/classify", json=huge)
    assert response.status_code == 422
    assert "is not finite (coordinates reach" in response.json()["detail"]
    batch = served.post("/classify", json={"gaits": [body, huge]})
    assert batch.status_code == 422
    assert batch.json()["detail"].startswith("gait 1: feature ")


def test_body_over_the_limit_answers_413(served: TestClient) -> None:
    body = orjson.dumps(gait_body(n_frames=3000))
    assert len(body) > 2_000_000
    response = served.post("/classify", content=body, headers={"content-type": "application/json"})
    # FastAPI's max_body_size (starlette's limiter) refuses it before the route runs; with a
    # declared Content-Length its answer is the plain text "Content Too Large".
    assert response.status_code == 413

    def chunks() -> Iterator[bytes]:  # no Content-Length: refused while streaming
        for start in range(0, len(body), 65536):
            yield body[start : start + 65536]

    streamed = served.post(
        "/classify", content=chunks(), headers={"content-type": "application/json"}
    )
    assert streamed.status_code == 413


def test_echo_size_floor_is_absent_by_default(served: TestClient) -> None:
    body = orjson.dumps(gait_body())
    response = served.post("/api/v1/echo-size", content=body)
    assert response.status_code == 404
    assert response.json() == {"detail": "Not Found"}
    assert "/api/v1/echo-size" not in served.get("/openapi.json").json()["paths"]


def test_echo_size_floor_with_benchmark_routes(
    migrated_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The benchmark's server (DEMEANOR_BENCHMARK_ROUTES=true) has the floor, under the same
    body limit as /classify."""
    monkeypatch.setenv("DEMEANOR_BENCHMARK_ROUTES", "true")
    settings = Settings(
        database_url=migrated_url,
        embedded_worker=False,
        data_dir=tmp_path,
        max_body_bytes=100_000,
    )
    assert settings.benchmark_routes is True
    with TestClient(create_app(settings)) as client:
        body = orjson.dumps(gait_body(n_frames=20))
        assert client.post("/api/v1/echo-size", content=body).json() == {"bytes": len(body)}
        assert "/api/v1/echo-size" in client.get("/openapi.json").json()["paths"]
        too_big = client.post("/api/v1/echo-size", content=b"x" * 100_001)
        assert too_big.status_code == 413
        assert "100000" in too_big.json()["detail"]


def test_multipart_bvh_upload_is_classified(served: TestClient, shared_data: Path) -> None:
    bvh = shared_data / "bandai_namco" / "dataset-1" / "dataset-1_walk_proud_001.bvh"
    response = served.post(
        "/classify", files={"file": (bvh.name, bvh.read_bytes(), "application/octet-stream")}
    )
    assert response.status_code == 200, response.text
    assert response.json()["file"] == bvh.name
    assert response.json()["level"] in LEVELS5
    unknown = served.post("/classify", files={"file": ("walk.txt", b"hello", "text/plain")})
    assert unknown.status_code == 422
    assert "suffix '.txt'" in unknown.json()["detail"]
    missing = served.post("/classify", files={"other": ("a.bvh", b"x", "text/plain")})
    assert missing.status_code == 422
    assert "no file field 'file'" in missing.json()["detail"]


def test_openapi_documents_the_manually_parsed_body(served: TestClient) -> None:
    schema = served.get("/openapi.json").json()
    body = schema["paths"]["/classify"]["post"]["requestBody"]["content"]
    assert body["application/json"]["schema"]["oneOf"][0]["required"] == ["fps", "joints"]
    assert "multipart/form-data" in body


def test_no_model_answers_503(fresh_database_url: str, tmp_path: Path) -> None:
    migrate(fresh_database_url)
    settings = Settings(database_url=fresh_database_url, embedded_worker=False, data_dir=tmp_path)
    with TestClient(create_app(settings)) as client:
        response = client.post("/classify", json=gait_body())
    assert response.status_code == 503
    assert response.json() == {"detail": "no classifier has been trained yet"}
