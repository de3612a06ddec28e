"""End to end: the demo study, a simulated crowd, `demeanor train`, then /classify.

On each database: a fresh database seeded with the demo study (smaller than the real demo, for
speed), served by a real uvicorn server with the embedded job worker; `demeanor simulate` takes
the study; `demeanor train` runs the job in-process; /classify answers a real BVH; every
malformed input answers 422; a second training, run by the server's embedded worker
(`demeanor train --wait`), activates a new version that /classify then reports.
"""

from __future__ import annotations

from pathlib import Path

import httpx
import orjson
import pytest

from service.cli import main
from service.config import Settings, get_settings
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.migrate import migrate
from service.db.repositories import models as model_rows
from service.demo import DEMO_SLUG, seed_demo
from service.web.app import create_app
from tests.integration.ml_support import gait_body, live_server

SMALL_DEMO = (("CMU", 12, 6), ("ICT", 8, 6), ("BML", 24, 12))
BVH = ("bandai_namco", "dataset-1", "dataset-1_walk_proud_001.bvh")


def _malformed() -> dict[str, bytes]:
    good = gait_body(n_frames=10)
    return {
        "not JSON": b"{not json",
        "missing joints": orjson.dumps({"fps": 30}),
        "wrong shape": orjson.dumps({"fps": 30, "joints": [[[0.0, 0.0, 0.0]] * 15] * 10}),
        "non-finite": b'{"fps": 30, "joints": [[[1e999, 0, 0]]]}',
        "too few frames": orjson.dumps({"fps": 30, "joints": good["joints"][:1]}),
        "fps out of range": orjson.dumps({"fps": 0.01, "joints": good["joints"]}),
        "bool": orjson.dumps({"fps": True, "joints": good["joints"]}),
        "joint names": orjson.dumps({**good, "joint_names": ["a"] * 16}),
    }


@pytest.mark.slow
def test_demo_study_to_classify(
    fresh_database_url: str,
    shared_data: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    migrate(fresh_database_url)
    engine = make_engine(fresh_database_url)
    factory = make_sessionmaker(engine)
    with session_scope(factory) as session:
        assert seed_demo(session, datasets=SMALL_DEMO, n_frames=90) is not None

    monkeypatch.setenv("DEMEANOR_DATABASE_URL", fresh_database_url)
    monkeypatch.setenv("DEMEANOR_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    settings = Settings(
        database_url=fresh_database_url,
        data_dir=tmp_path,
        embedded_worker=True,  # the single-machine default: a consumer inside the app
        model_refresh_s=0,
    )
    try:
        with live_server(create_app(settings)) as url, httpx.Client(base_url=url) as http:
            before = http.post("/classify", json=gait_body())
            assert before.status_code == 503
            assert before.json() == {"detail": "no classifier has been trained yet"}

            assert (
                main(
                    [
                        "simulate",
                        "--url",
                        url,
                        "--study",
                        DEMO_SLUG,
                        "--participants",
                        "30",
                        "--concurrency",
                        "4",
                        "--seed",
                        "3",
                    ]
                )
                == 0
            )
            capsys.readouterr()

            assert main(["train", "--study", DEMO_SLUG, "--repeats", "3"]) == 0
            assert "is active" in capsys.readouterr().out
            with session_scope(factory, write=False) as session:
                first = model_rows.active_model_version_id(session)
                version = model_rows.get_model_version(session, first or -1)
                # three datasets: the paper's full table layout
                rows = [r["name"] for r in version.metrics["cross_dataset"]["rows"]]
                present = sorted(version.metrics["label_distribution5"])
            assert rows == [
                "All",
                "BML+CMU",
                "BML+ICT",
                "BML",
                "BML->CMU",
                "BML->ICT",
                "BML->CMU+ICT",
            ]

            bvh = shared_data.joinpath(*BVH)
            answer = http.post("/classify", files={"file": (bvh.name, bvh.read_bytes())})
            assert answer.status_code == 200, answer.text
            assert answer.json()["level"] in {"HS", "S", "N", "D", "HD"}
            assert answer.json()["model"]["id"] == first

            for case, body in _malformed().items():
                response = http.post(
                    "/classify", content=body, headers={"content-type": "application/json"}
                )
                assert response.status_code == 422, case
                assert response.json()["detail"], case

            # Second training, executed by the server's embedded worker.
            assert main(["train", "--study", DEMO_SLUG, "--repeats", "2", "--wait"]) == 0
            capsys.readouterr()
            with session_scope(factory, write=False) as session:
                second = model_rows.active_model_version_id(session)
            assert second is not None and second != first
            again = http.post("/api/v1/classify", files={"file": (bvh.name, bvh.read_bytes())})
            assert again.json()["model"]["id"] == second

            # Algorithm 1 over the labels the active model was trained on.
            for level in present:
                character = http.get("/api/v1/characters", params={"level": level, "seed": 1})
                assert character.status_code == 200, character.text
                assert character.json()["level"] == level
                assert character.json()["model_version_id"] == second
    finally:
        get_settings.cache_clear()
        engine.dispose()
