"""The classify lane (``service.web.classify_lane``) against the route it stands in front of.

Two apps on one database, one with the lane and one without (``classify_lane=False``), get the
same requests: every answer must have the same status, decoded body and headers, and the
lane's counters must show which of the two paths answered, so that a lane that handed
everything on (or served what it should not) fails here.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from httpx import Response
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.db.migrate import migrate
from service.web.app import create_app
from service.web.classify_lane import ClassifyLane
from service.web.routes.classify import INLINE_BODY_BYTES
from tests.integration.ml_support import gait_body, store_trained_model

NPY = {"content-type": "application/x-npy"}
JSON = {"content-type": "application/json"}


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def settings(url: str, folder: Path, *, lane: bool) -> Settings:
    return Settings(
        database_url=url,
        embedded_worker=False,
        data_dir=folder,
        # The lane serves from the cache between two refreshes; 0 would hand every request on.
        model_refresh_s=600,
        max_body_bytes=2_000_000,
        classify_lane=lane,
    )


@pytest.fixture
def apps(
    migrated_url: str, tmp_path: Path, factory: sessionmaker[Session]
) -> Iterator[tuple[TestClient, TestClient]]:
    store_trained_model(factory)
    with (
        TestClient(create_app(settings(migrated_url, tmp_path / "a", lane=True))) as fast,
        TestClient(create_app(settings(migrated_url, tmp_path / "b", lane=False))) as reference,
    ):
        # The first request loads the model (the route does, off the loop); later ones find it.
        body = npy(np.array(gait_body(n_frames=60)["joints"]))
        for client in (fast, reference):
            assert client.post("/classify?fps=30", content=body, headers=NPY).status_code == 200
        yield fast, reference


def lane_of(client: TestClient) -> ClassifyLane:
    stack = client.app.middleware_stack  # type: ignore[attr-defined]  (built on first request)
    assert isinstance(stack, ClassifyLane)
    return stack


def same_answer(fast: Response, reference: Response) -> None:
    """The same status, decoded body and headers (a gzipped body's length aside: gzip writes
    the time into its header, so two compressions of one answer may differ in bytes)."""
    assert fast.status_code == reference.status_code, fast.text
    assert fast.content == reference.content
    names = ["content-type", "content-encoding", "vary", "set-cookie"]
    if fast.headers.get("content-encoding") is None:
        names.append("content-length")
    for name in names:
        assert fast.headers.get(name) == reference.headers.get(name), name


GAIT = np.array(gait_body(n_frames=150, seed=3)["joints"])
BATCH = {
    "gaits": [
        {**gait_body(n_frames=90, seed=4), "id": "first"},
        {**gait_body(n_frames=120, seed=5), "units": "cm"},
    ]
}
SERVED: dict[str, tuple[str, bytes, dict[str, str]]] = {
    "npy float64": ("/classify?fps=30", npy(GAIT), NPY),
    "npy float32, units in the query": (
        "/classify?fps=30&units=mm", npy((GAIT * 1000).astype(np.float32)), NPY
    ),
    "npy on /api/v1": ("/api/v1/classify?fps=30", npy(GAIT), NPY),
    "JSON, one gait": ("/classify", orjson.dumps({"fps": 30, "joints": GAIT.tolist()}), JSON),
    "JSON with a charset": (
        "/classify",
        orjson.dumps({"fps": 30, "joints": GAIT.tolist()}),
        {"content-type": "application/json; charset=utf-8"},
    ),
    "JSON batch": ("/api/v1/classify", orjson.dumps(BATCH), JSON),
}


@pytest.mark.parametrize("case", list(SERVED))
def test_the_lane_serves_the_common_case_with_the_routes_answer(
    apps: tuple[TestClient, TestClient], case: str
) -> None:
    fast, reference = apps
    path, body, headers = SERVED[case]
    before = lane_of(fast).served
    same_answer(fast.post(path, content=body, headers=headers),
                reference.post(path, content=body, headers=headers))
    assert lane_of(fast).served == before + 1


def _chunks(body: bytes) -> Iterator[bytes]:
    yield body[: len(body) // 2]
    yield body[len(body) // 2 :]


LONG = np.array(gait_body(n_frames=2_000, seed=6)["joints"])
# Each case: path, body, headers, the status both paths answer.
HANDED_ON: dict[str, tuple[str, bytes, dict[str, str], int]] = {
    "a malformed .npy (fps missing)": ("/classify", npy(GAIT), NPY, 422),
    "a .npy too short to classify": ("/classify?fps=30", npy(GAIT[:5]), NPY, 422),
    "malformed JSON": ("/classify", b'{"fps": 30, "joints": [[[0, 0', JSON, 422),
    "JSON without joints": ("/classify", b'{"fps": 30}', JSON, 422),
    "a body over the inline limit": ("/classify?fps=30", npy(LONG), NPY, 200),
    "another content type": (
        "/classify", orjson.dumps({"fps": 30, "joints": GAIT.tolist()}),
        {"content-type": "text/plain"}, 200,
    ),
    "no declared length (chunked)": ("/classify?fps=30", npy(GAIT), NPY, 200),
}
CHUNKED = {"no declared length (chunked)"}  # sent in pieces, without a Content-Length


@pytest.mark.parametrize("case", list(HANDED_ON))
def test_everything_else_goes_to_the_route(
    apps: tuple[TestClient, TestClient], case: str
) -> None:
    fast, reference = apps
    path, body, headers, status = HANDED_ON[case]
    lane = lane_of(fast)
    served, handed_on = lane.served, lane.handed_on
    answers = [
        client.post(path, content=_chunks(body) if case in CHUNKED else body, headers=headers)
        for client in (fast, reference)
    ]
    same_answer(*answers)
    assert (lane.served, lane.handed_on) == (served, handed_on + 1)
    assert answers[0].status_code == status, answers[0].text
    if status == 422:
        assert answers[0].json()["detail"]
    if case == "a body over the inline limit":
        assert len(body) > INLINE_BODY_BYTES


def test_a_multipart_upload_goes_to_the_route(apps: tuple[TestClient, TestClient]) -> None:
    fast, reference = apps
    lane = lane_of(fast)
    served = lane.served
    files = {"file": ("walk.npy", npy(GAIT), "application/octet-stream")}
    answers = [client.post("/classify", files=files, data={"units": "m"})
               for client in (fast, reference)]
    assert answers[0].status_code == 200, answers[0].text
    assert answers[0].json() == answers[1].json()
    assert lane.served == served


def test_without_a_model_the_route_answers_503(fresh_database_url: str, tmp_path: Path) -> None:
    migrate(fresh_database_url)  # a database of its own: no model trained there
    with TestClient(create_app(settings(fresh_database_url, tmp_path, lane=True))) as client:
        response = client.post("/classify?fps=30", content=npy(GAIT), headers=NPY)
        assert response.status_code == 503 and response.json()["detail"]
        assert lane_of(client).served == 0 and lane_of(client).handed_on == 1


def test_other_requests_pass_the_lane_untouched(apps: tuple[TestClient, TestClient]) -> None:
    fast, _ = apps
    lane = lane_of(fast)
    counts = lane.served, lane.handed_on
    assert fast.get("/healthz").status_code == 200
    assert fast.get("/classify").status_code == 405  # not a POST: the router says so
    assert (lane.served, lane.handed_on) == counts
