"""Compile, or load from numba's cache, every kernel that /classify runs, before a request needs it.

A fresh process pays for numba on first use: importing it (about half a second), then loading each
kernel from the on-disk cache (a second or two for all of them), or compiling it (tens of seconds
when there is no cache yet, e.g. the first run after an install). ``warm_up`` runs each kernel
once on a small synthetic input, with the argument types a request uses (so the specialisations a
request needs are the ones compiled): the features of a gait (``frame_kernels``), the ``.npy``
body's conversion (``npy_payload``), the JSON body scanner (``joint_scanner``) and the SVMs
(``svm_kernel``).

The web app starts it in a background thread when it starts (``start_warm_up``, from the
/classify router's lifespan), so the server answers at once while the kernels load, and a model
load (``serving.load_model_version``) runs it in the loading thread if it has not finished.
Idempotent and thread-safe: the work is done once per process.
"""

from __future__ import annotations

import io
import logging
import threading

import numpy as np
import orjson

__all__ = ["start_warm_up", "warm_up"]

logger = logging.getLogger(__name__)

_lock = threading.Lock()
_done = threading.Event()


def warm_up() -> None:
    """Load or compile the /classify kernels in this process (once; later calls return)."""
    if _done.is_set():
        return
    with _lock:
        if _done.is_set():
            return
        walk = _walk()
        _warm_features(walk)
        _warm_npy_reader(walk)
        _warm_joint_scanner(walk)
        _warm_svm_kernel()
        _done.set()


def start_warm_up() -> threading.Thread | None:
    """``warm_up`` in a daemon thread (None when it is already done); failures are logged,
    never raised: the first request then pays for whatever is left."""
    if _done.is_set():
        return None

    def run() -> None:
        try:
            warm_up()
        except Exception:  # a warm-up must never take the server down
            logger.exception("warming up the /classify kernels failed")

    thread = threading.Thread(target=run, name="demeanor-classify-warm-up", daemon=True)
    thread.start()
    return thread


def _walk() -> np.ndarray:
    """One second of a synthetic walk at 30 fps (T x 16 x 3, metres)."""
    from service.core.gait.synth import random_walker_params, synthesize_walk

    params = random_walker_params(np.random.default_rng(0))
    return np.asarray(synthesize_walk(params, n_frames=30, fps=30.0, seed=0).frames)


def _warm_features(walk: np.ndarray) -> None:
    from service.core.gait import Gait
    from service.core.gait.features import compute_features_many

    # A Gait's frames, as a request's: the read-only float64 arrays the kernels are typed for.
    compute_features_many([Gait(frames=walk, fps=30.0)])


def _warm_joint_scanner(walk: np.ndarray) -> None:
    from service.modeling.gait_payload import parse_classify_body

    parse_classify_body(orjson.dumps({"fps": 30.0, "joints": np.round(walk, 5).tolist()}))


def _warm_npy_reader(walk: np.ndarray) -> None:
    from service.modeling.npy_payload import gait_from_npy

    # Both dtypes a .npy body may carry: each is its own specialisation of the conversion.
    for dtype in (np.float32, np.float64):
        buffer = io.BytesIO()
        np.save(buffer, walk.astype(dtype), allow_pickle=False)
        gait_from_npy(buffer.getvalue(), {"fps": "30"}, set())


def _warm_svm_kernel() -> None:
    from service.modeling.svm_kernel import SvmKernel

    SvmKernel.placeholder(n_features=29).evaluate(np.zeros((1, 29)), reuse=True)
