"""The /classify kernels are loaded at app start and model load, with the types a request uses."""

from __future__ import annotations

import io
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.core.gait import frame_kernels
from service.db.engine import make_engine, make_sessionmaker
from service.db.migrate import migrate
from service.modeling import joint_scanner, svm_kernel, warmup
from service.web.app import create_app
from tests.conftest import REPO_ROOT
from tests.integration.ml_support import gait_body, store_trained_model


def _dispatchers() -> dict[str, Any]:
    return {
        "frame stage": frame_kernels._jit_frame_stage,
        "feature stage": frame_kernels._jit_feature_stage,
        "npy conversion": frame_kernels._jit_to_float64,
        "json scanner": joint_scanner._compiled,
        "svm": svm_kernel._jit_evaluate,
    }


def _signatures() -> dict[str, int]:
    return {name: len(d.signatures) for name, d in _dispatchers().items()}


def test_requests_after_the_warm_up_compile_nothing_new(
    migrated_url: str, tmp_path: Path, factory: sessionmaker[Session]
) -> None:
    warmup.warm_up()
    before = _signatures()
    assert all(count >= 1 for count in before.values()), before
    store_trained_model(factory)
    settings = Settings(
        database_url=migrated_url, embedded_worker=False, data_dir=tmp_path, model_refresh_s=0
    )
    body = gait_body(n_frames=120, seed=2)
    with TestClient(create_app(settings)) as client:
        assert client.post("/classify", json=body).status_code == 200
        for dtype in (np.float64, np.float32):
            buffer = io.BytesIO()
            np.save(buffer, np.array(body["joints"], dtype=dtype))
            npy = client.post(
                "/classify?fps=30",
                content=buffer.getvalue(),
                headers={"content-type": "application/x-npy"},
            )
            assert npy.status_code == 200, npy.text
    # The warm-up compiled the very specialisations that JSON and npy requests run.
    assert _signatures() == before


def test_a_fresh_process_warms_up_at_start_and_its_first_classify_answers(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'fresh.db'}"
    migrate(url)
    engine = make_engine(url)
    try:
        store_trained_model(make_sessionmaker(engine))
    finally:
        engine.dispose()
    script = textwrap.dedent(
        f"""
        import sys
        from fastapi.testclient import TestClient
        from service.config import Settings
        from service.modeling import warmup
        from service.web.app import create_app
        from tests.integration.ml_support import gait_body

        settings = Settings(database_url={url!r}, embedded_worker=False,
                            data_dir={str(tmp_path)!r})
        assert not warmup._done.is_set()  # nothing was loaded before the app starts
        with TestClient(create_app(settings)) as client:
            # The start-up warm-up runs in the background; wait for it, then classify.
            assert warmup._done.wait(timeout=600)
            response = client.post("/classify", json=gait_body(n_frames=90, seed=1))
            print(response.status_code, response.json()["level"])
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    status, level = done.stdout.split()
    assert status == "200" and level in {"HS", "S", "N", "D", "HD"}
