"""QA item 10: a gait too short for every feature to be measured is refused with 422 by every
entry point of the classifier (JSON, batch, multipart, ``demeanor classify``), by one rule."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from service.cli import main
from service.config import Settings, get_settings
from service.modeling.gait_minimum import CLASSIFY_MINIMUM, GaitMinimum
from service.web.app import create_app
from tests.integration.ml_support import gait_body, store_trained_model


@pytest.fixture
def served(
    migrated_url: str, tmp_path: Path, factory: sessionmaker[Session]
) -> Iterator[TestClient]:
    store_trained_model(factory)
    settings = Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
    with TestClient(create_app(settings)) as client:
        yield client


def _gait(n_frames: int, fps: float = 30.0) -> dict[str, object]:
    body = gait_body(n_frames=max(n_frames, 2))
    return {"fps": fps, "joints": body["joints"][:n_frames]}


@pytest.mark.parametrize(
    ("fps", "expected"),
    # max(4, ceil(0.5 s x fps)), worked by hand.
    [(1.0, 4), (2.0, 4), (7.0, 4), (8.0, 4), (9.0, 5), (29.97, 15), (30.0, 15), (120.0, 60)],
)
def test_the_rule_is_four_frames_and_half_a_second(fps: float, expected: int) -> None:
    assert GaitMinimum(frames=4, seconds=0.5) == CLASSIFY_MINIMUM
    assert CLASSIFY_MINIMUM.frames_at(fps) == expected


@pytest.mark.parametrize("n_frames", [2, 3, 14])
def test_a_short_gait_is_refused_naming_its_frames_and_the_minimum(
    served: TestClient, n_frames: int
) -> None:
    response = served.post("/classify", json=_gait(n_frames))
    assert response.status_code == 422, response.text
    assert response.json() == {
        "detail": f"the gait has {n_frames} frame(s) at 30 fps ({n_frames / 30:.3g} s); "
        "classifying needs at least 15 frames at 30 fps (at least 4 frames and 0.5 s: jerk "
        "needs 4 frames, a foot strike a 0.5 s window)"
    }


def test_the_frame_rule_holds_at_a_low_rate(served: TestClient) -> None:
    # Three frames at 2 fps last 1.5 s, yet jerk still needs a fourth frame.
    response = served.post("/api/v1/classify", json=_gait(3, fps=2.0))
    assert response.status_code == 422
    assert "at least 4 frames at 2 fps" in response.json()["detail"]


def test_a_gait_at_the_minimum_is_classified(served: TestClient) -> None:
    response = served.post("/classify", json=_gait(15))
    assert response.status_code == 200, response.text
    assert response.json()["level"] in {"HS", "S", "N", "D", "HD"}


def test_a_batch_names_the_short_gait(served: TestClient) -> None:
    response = served.post("/classify", json={"gaits": [_gait(30), _gait(3)]})
    assert response.status_code == 422
    assert response.json()["detail"].startswith("gait 1 has 3 frame(s) at 30 fps")


def test_a_short_upload_is_refused_naming_the_file(served: TestClient) -> None:
    short = json.dumps(_gait(5)).encode()
    files = [
        ("file", ("long.json", json.dumps(_gait(40)).encode(), "application/json")),
        ("file", ("short.json", short, "application/json")),
    ]
    response = served.post("/classify", files=files)
    assert response.status_code == 422
    assert response.json()["detail"].startswith(
        "file 'short.json' has 5 frame(s) at 30 fps (0.167 s); classifying needs at least 15"
    )


def test_the_cli_refuses_a_short_file(
    migrated_url: str,
    factory: sessionmaker[Session],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", migrated_url)
    monkeypatch.setenv("DEMEANOR_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    try:
        store_trained_model(factory)
        (tmp_path / "long.json").write_text(json.dumps(_gait(15)))
        assert main(["classify", str(tmp_path / "long.json")]) == 0
        assert json.loads(capsys.readouterr().out)[0]["level"] in {"HS", "S", "N", "D", "HD"}
        short = tmp_path / "short.json"
        short.write_text(json.dumps(_gait(3)))
        assert main(["classify", str(tmp_path / "long.json"), str(short)]) == 2
        captured = capsys.readouterr()
        assert captured.out == ""
        assert f"file '{short}' has 3 frame(s) at 30 fps" in captured.err
        assert "classifying needs at least 15 frames at 30 fps" in captured.err
    finally:
        get_settings.cache_clear()


def test_openapi_states_the_minimum(served: TestClient) -> None:
    schema = served.get("/openapi.json").json()
    body = schema["paths"]["/classify"]["post"]["requestBody"]["content"]["application/json"]
    joints = body["schema"]["oneOf"][0]["properties"]["joints"]
    assert joints["minItems"] == 4
    assert "at least 4 frames and 0.5 s (max(4, ceil(0.5 x fps)) frames)" in joints["description"]
    answers = schema["paths"]["/classify"]["post"]["responses"]["422"]["description"]
    assert "too short to classify (it needs at least 4 frames and 0.5 s)" in answers
