"""Helpers shared by the model tests (engineer G): a stored model version, a live server."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.core.classifier import DominanceClassifier
from service.core.classifier.labels import to_level3
from service.core.gait.features import FEATURE_NAMES, FEATURE_VERSION, compute_features_many
from service.core.gait.synth import random_walker_params, synthesize_walk
from service.db.engine import session_scope
from service.db.repositories import models as model_rows
from service.modeling.serving import dump_artifact

LEVELS = np.array(["HS", "S", "N", "D", "HD"])


def synthetic_training_set(n: int = 30, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Features of ``n`` synthetic walks, labelled by the quintile of their mean hand speed."""
    rng = np.random.default_rng(seed)
    gaits = [
        synthesize_walk(random_walker_params(rng), n_frames=90, fps=30.0, seed=i) for i in range(n)
    ]
    features = compute_features_many(gaits)
    speed = features[:, FEATURE_NAMES.index("speed_rhand")]
    ranks = np.argsort(np.argsort(speed))
    labels = LEVELS[(ranks * 5) // n]
    return features, labels


def store_trained_model(factory: sessionmaker[Session], *, seed: int = 0) -> int:
    """Fit both classifiers on synthetic walks, store them as a model version, activate it."""
    features, y5 = synthetic_training_set(seed=seed)
    y3 = to_level3(y5)
    model5 = DominanceClassifier().fit(features, y5)
    model3 = DominanceClassifier().fit(features, y3)
    artifact, digest = dump_artifact(
        level5=model5, level3=model3, feature_names=list(FEATURE_NAMES)
    )
    with session_scope(factory) as session:
        version = model_rows.add_model_version(
            session,
            artifact=artifact,
            artifact_sha256=digest,
            feature_version=FEATURE_VERSION,
            feature_names=list(FEATURE_NAMES),
            training_gait_ids=[f"synthetic_{i}" for i in range(len(y5))],
            n_train=len(y5),
            accuracy3=0.5,
            accuracy5=0.25,
            metrics={"source": "synthetic test walks"},
        )
        model_rows.activate_model_version(session, version.id)
        return version.id


def gait_body(n_frames: int = 120, seed: int = 0) -> dict[str, Any]:
    gait = synthesize_walk(
        random_walker_params(np.random.default_rng(seed)), n_frames=n_frames, fps=30.0, seed=seed
    )
    return {"fps": gait.fps, "joints": gait.frames.tolist()}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@contextmanager
def live_server(app: Any, **config: Any) -> Iterator[str]:
    """Serve ``app`` with uvicorn on a free loopback port in a thread; yields its base URL.

    ``config`` adds to (or replaces) the ``uvicorn.Config`` options given here.
    """
    import uvicorn

    port = free_port()
    options: dict[str, Any] = {"log_level": "warning", "lifespan": "on", **config}
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, **options))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the test server did not start")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)


def seed_small_study(
    factory: sessionmaker[Session],
    slug: str,
    *,
    datasets: tuple[tuple[str, int, int], ...] = (("CMU", 12, 6), ("BML", 24, 12)),
    n_frames: int = 90,
    seed: int = 0,
) -> None:
    """An open study of synthetic walkers (the demo's recipe, fewer and shorter gaits)."""
    from service.db.models.study import StudyStatus
    from service.studies.setup import DatasetSpec, add_gaits, create_study

    rng = np.random.default_rng(seed)
    with session_scope(factory) as session:
        create_study(
            session,
            slug=slug,
            title=f"test study {slug}",
            datasets=[DatasetSpec(name, subset) for name, _n, subset in datasets],
            status=StudyStatus.OPEN.value,
            completion_code="TEST-DONE",
        )
        for name, n_gaits, subset in datasets:
            gaits = [
                (
                    f"{name}_{i + 1:03d}",
                    synthesize_walk(
                        random_walker_params(rng),
                        n_frames=n_frames,
                        fps=30.0,
                        seed=int(rng.integers(2**31)),
                    ),
                )
                for i in range(n_gaits)
            ]
            add_gaits(session, slug, name, gaits, subset_size=subset)


def run_simulated_crowd(url: str, slug: str, *, participants: int, seed: int = 0) -> Any:
    """Let H's simulated crowd take the study through the HTTP participant API."""
    import asyncio

    from service.simulation.crowd import CrowdConfig, run_crowd

    report = asyncio.run(
        run_crowd(
            CrowdConfig(
                urls=(url,),
                study=slug,
                participants=participants,
                concurrency=4,
                seed=seed,
                stimulus_fetch="once",
            )
        )
    )
    if report.failed or report.sessions_completed != participants:
        raise RuntimeError(f"the simulated crowd did not complete: {report.summary()}")
    return report
