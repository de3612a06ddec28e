"""POST /classify with a binary .npy body: the same answers as JSON, and a 422 for each fault."""

from __future__ import annotations

import io
import struct
import urllib.parse
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.core.gait import load_gait
from service.modeling.gait_payload import GaitPayloadError
from service.modeling.npy_payload import gait_from_npy, query_fields
from service.web.app import create_app
from tests.integration.ml_support import gait_body, store_trained_model

NPY = {"content-type": "application/x-npy"}


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def npy_with_header(header: str, data: bytes, version: tuple[int, int] = (1, 0)) -> bytes:
    """A hand-made .npy: magic, version, header length, header text, data."""
    text = header.encode("latin1")
    length = struct.pack("<H" if version == (1, 0) else "<I", len(text))
    return b"\x93NUMPY" + bytes(version) + length + text + data


@pytest.fixture
def served(
    migrated_url: str, tmp_path: Path, factory: sessionmaker[Session]
) -> Iterator[TestClient]:
    store_trained_model(factory)
    settings = Settings(
        database_url=migrated_url,
        embedded_worker=False,
        data_dir=tmp_path,
        model_refresh_s=0,
        max_body_bytes=2_000_000,
    )
    with TestClient(create_app(settings)) as client:
        yield client


def test_npy_and_json_bodies_of_the_same_gait_answer_the_same(served: TestClient) -> None:
    body = gait_body(n_frames=150, seed=3)
    frames = np.array(body["joints"])
    as_json = served.post("/classify", json=body)
    as_npy = served.post("/classify?fps=30", content=npy(frames), headers=NPY)
    assert as_json.status_code == 200 and as_npy.status_code == 200, as_npy.text
    assert as_npy.json() == as_json.json()
    assert served.post("/api/v1/classify?fps=30", content=npy(frames), headers=NPY).json() == (
        as_json.json()
    )


def test_float32_big_endian_and_fortran_order_read_the_same_numbers(served: TestClient) -> None:
    frames = np.array(gait_body(n_frames=90, seed=5)["joints"]).astype(np.float32)
    # JSON of the float32 values (each printed as the float64 it converts to exactly).
    reference = served.post(
        "/classify", json={"fps": 30, "joints": frames.astype(np.float64).tolist()}
    ).json()
    for variant in (frames, frames.astype(">f4"), np.asfortranarray(frames)):
        answer = served.post("/classify?fps=30", content=npy(variant), headers=NPY)
        assert answer.status_code == 200, answer.text
        assert answer.json() == reference


def test_units_query_scales_like_json_units(served: TestClient) -> None:
    body = gait_body(n_frames=90, seed=6)
    frames = np.array(body["joints"]) * 4  # quarter metres: an exact conversion
    json_answer = served.post("/classify", json={**body, "joints": frames.tolist(), "units": 0.25})
    npy_answer = served.post("/classify?fps=30&units=0.25", content=npy(frames), headers=NPY)
    assert npy_answer.json() == json_answer.json()
    in_cm = served.post("/classify?fps=30&units=cm", content=npy(frames * 25), headers=NPY)
    assert in_cm.status_code == 200, in_cm.text


def test_a_real_walk_as_npy(served: TestClient, shared_data: Path) -> None:
    gait = load_gait(shared_data / "bandai_namco/dataset-1/dataset-1_walk_proud_001.bvh")
    as_json = served.post("/classify", json={"fps": gait.fps, "joints": gait.frames.tolist()})
    as_npy = served.post(f"/classify?fps={gait.fps!r}", content=npy(gait.frames), headers=NPY)
    assert as_npy.status_code == 200, as_npy.text
    assert as_npy.json() == as_json.json()


GOOD = np.array(gait_body(n_frames=30)["joints"])
GOOD_DATA = GOOD.astype("<f8").tobytes()
HEADER = "{'descr': '<f8', 'fortran_order': False, 'shape': (30, 16, 3), }"
NAN = GOOD.copy()
NAN[7, 3, 1] = np.nan

# case -> (query string, body, words the 422 detail must contain)
MALFORMED: dict[str, tuple[str, bytes, str]] = {
    "empty body": ("fps=30", b"", "the body is empty"),
    "JSON sent as npy": ("fps=30", orjson.dumps(gait_body()), "not a .npy file"),
    "bad magic": ("fps=30", b"\x93NUMPZ" + npy(GOOD)[6:], "not a .npy file"),
    "unknown version": ("fps=30", npy_with_header(HEADER, GOOD_DATA, (9, 0)), "version is 9.0"),
    "truncated header": ("fps=30", npy(GOOD)[:40], "truncated"),
    "header not a dict": (
        "fps=30",
        npy_with_header("[1, 2, 3]" + " " * 20 + "\n", GOOD_DATA),
        "header is not a dict",
    ),
    "header with an extra key": (
        "fps=30",
        npy_with_header(HEADER[:-2] + "'extra': 1, }\n", GOOD_DATA),
        "exactly 'descr', 'fortran_order' and 'shape'",
    ),
    "header code, not a literal": (
        "fps=30",
        npy_with_header("__import__('os').system('true')\n", GOOD_DATA),
        "header is not a dict",
    ),
    "shape not a tuple": (
        "fps=30",
        npy_with_header(
            "{'descr': '<f8', 'fortran_order': False, 'shape': [30, 16, 3]}\n", GOOD_DATA
        ),
        "shape is [30, 16, 3]",
    ),
    "integer dtype": ("fps=30", npy(GOOD.astype(np.int64)), "dtype '<i8'"),
    "pickled objects": (
        "fps=30",
        npy_with_header(HEADER.replace("<f8", "|O"), GOOD_DATA),
        "dtype '|O'",
    ),
    "float16": ("fps=30", npy(GOOD.astype(np.float16)), "dtype '<f2'"),
    "wrong shape": ("fps=30", npy(GOOD[:, :15]), "shape (30, 15, 3); expected (frames, 16, 3)"),
    "flat array": ("fps=30", npy(GOOD.ravel()), "shape (1440,)"),
    "data shorter than the shape": ("fps=30", npy(GOOD)[:-8], "need exactly 11520"),
    "data longer than the shape": ("fps=30", npy(GOOD) + b"\0" * 8, "need exactly 11520"),
    "non-finite": (
        "fps=30",
        npy(NAN),
        "the .npy array contains a non-finite value (nan) at frame 7, joint head, axis y",
    ),
    "non-finite float32": (
        "fps=30",
        npy(NAN.astype(np.float32)),
        "the .npy array contains a non-finite value (nan) at frame 7, joint head, axis y",
    ),
    "units overflowing a coordinate": (
        "fps=30&units=1000",
        npy(np.where(np.isnan(NAN), 1e306, NAN)),
        "the .npy array value 1e+306 at frame 7, joint head, axis y overflows in units '1000'",
    ),
    "infinite, big-endian": (
        "fps=30",
        npy(np.where(np.isnan(NAN), -np.inf, NAN).astype(">f8")),
        "the .npy array contains a non-finite value (-inf) at frame 7, joint head, axis y",
    ),
    "fps missing": ("", npy(GOOD), "fps is missing"),
    "fps not a number": (
        "fps=fast",
        npy(GOOD),
        "fps is 'fast'; expected a number between 1 and 1000",
    ),
    "fps out of range": (
        "fps=5000",
        npy(GOOD),
        "fps is '5000'; expected a number between 1 and 1000",
    ),
    "fps NaN": ("fps=nan", npy(GOOD), "fps is 'nan'"),
    "fps twice": ("fps=30&fps=60", npy(GOOD), "fps is given more than once"),
    "unknown units": ("fps=30&units=furlong", npy(GOOD), "units is 'furlong'"),
    "unknown query parameter": (
        "fps=30&speed=1",
        npy(GOOD),
        "unexpected query parameter(s) ['speed']",
    ),
    "too few frames": ("fps=30", npy(GOOD[:10]), "has 10 frame(s) at 30 fps"),
    "one frame": ("fps=30", npy(GOOD[:1]), "has 1 frame(s) at 30 fps"),
    "no frames": ("fps=30", npy(GOOD[:0]), "has 0 frame(s) at 30 fps"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_each_malformed_npy_body_is_a_422_naming_it(served: TestClient, case: str) -> None:
    query, body, expected = MALFORMED[case]
    response = served.post(f"/classify?{query}", content=body, headers=NPY)
    assert response.status_code == 422, (case, response.text)
    detail = response.json()["detail"]
    assert isinstance(detail, str)
    assert expected in detail, (case, detail)


def test_the_parser_never_raises_anything_but_its_errors() -> None:
    rng = np.random.default_rng(0)
    body = npy(GOOD)
    for _ in range(300):
        mutated = bytearray(body[: rng.integers(0, 200)])
        for position in rng.integers(0, max(1, len(mutated)), size=3):
            if mutated:
                mutated[position] = int(rng.integers(0, 256))
        try:
            gait_from_npy(bytes(mutated) + body[len(mutated) :], {"fps": "30"}, set())
        except GaitPayloadError:
            pass
        except Exception as exc:  # the too-short rule raises the service's 422 error
            assert type(exc).__name__ == "Unprocessable", exc


def test_openapi_documents_the_npy_body_and_its_query(served: TestClient) -> None:
    operation = served.get("/openapi.json").json()["paths"]["/classify"]["post"]
    assert "application/x-npy" in operation["requestBody"]["content"]
    assert {"fps", "units"} <= {p["name"] for p in operation["parameters"]}


@pytest.mark.parametrize(
    "query",
    [
        "",
        "fps=30",
        "fps=30&units=cm",
        "fps=3%30",
        "units=m+m&fps=1",
        "fps=30&fps=60",
        "a&fps=",
        "&&fps=2&",
    ],
)
def test_query_fields_read_what_parse_qsl_reads(query: str) -> None:
    pairs = urllib.parse.parse_qsl(query, keep_blank_values=True)
    fields, repeated = query_fields(query.encode())
    assert fields == dict(pairs)
    assert repeated == {name for name, _ in pairs if [n for n, _ in pairs].count(name) > 1}
