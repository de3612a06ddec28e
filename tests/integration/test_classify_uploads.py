"""QA item 15: an upload the importer refuses is reported under the client's file name, never
under the server's temporary copy (/tmp/demeanor-upload-.../upload.bvh)."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.db.engine import make_engine, make_sessionmaker
from service.web.app import create_app
from tests.integration.ml_support import store_trained_model


@pytest.fixture
def served(migrated_url: str, tmp_path: Path) -> Iterator[TestClient]:
    engine = make_engine(migrated_url)
    factory: sessionmaker[Session] = make_sessionmaker(engine)
    store_trained_model(factory)
    engine.dispose()
    settings = Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
    with TestClient(create_app(settings)) as client:
        yield client


BAD_UPLOADS: dict[str, tuple[str, bytes, str]] = {
    "text as BVH": (
        "walk.bvh",
        b"hello",
        "file 'walk.bvh': no line \"MOTION\" found; expected a HIERARCHY and a MOTION section",
    ),
    "a list as gait JSON": (
        "my walk.json",
        b"[1, 2]",
        "file 'my walk.json': gait JSON is a list; expected an object with fps and joints",
    ),
    "broken JSON": ("g.json", b"{", "file 'g.json': not valid JSON (Expecting property name"),
    "bytes as npy": ("g.npy", b"\x93NUMPY\x01\x00", "file 'g.npy': not a numeric .npy array"),
    "two CSV columns": ("g.csv", b"a,b\n1,2\n", "file 'g.csv': line 1 has 2 columns"),
    "not UTF-8 CSV": ("g.csv", b"\xff\xfe", "file 'g.csv': 'utf-8' codec can't decode"),
}


@pytest.mark.parametrize("case", list(BAD_UPLOADS))
def test_an_import_error_names_the_clients_file_only(served: TestClient, case: str) -> None:
    name, data, expected = BAD_UPLOADS[case]
    response = served.post("/classify", files={"file": (name, data, "application/octet-stream")})
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert detail.startswith(expected), detail
    for leak in (tempfile.gettempdir(), "demeanor-upload-", "upload."):
        assert leak not in detail, detail


def test_a_truncated_real_bvh_names_the_clients_file(served: TestClient, shared_data: Path) -> None:
    bvh = shared_data / "bandai_namco" / "dataset-1" / "dataset-1_walk_proud_001.bvh"
    text = bvh.read_bytes()
    motion = text.index(b"MOTION")
    cut = text[: motion + 40]  # the MOTION header without its frames
    response = served.post("/classify", files={"file": ("proud.bvh", cut, "text/plain")})
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert detail.startswith("file 'proud.bvh': ")
    assert tempfile.gettempdir() not in detail and "upload.bvh" not in detail
