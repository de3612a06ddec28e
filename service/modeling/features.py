"""The 29 features of stored stimuli, computed once per feature version and cached."""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session, sessionmaker

from service.core.gait.features import FEATURE_NAMES, FEATURE_VERSION, features_from_frames
from service.db.engine import session_scope
from service.db.repositories.labels import StimulusRow, cached_features, store_features

__all__ = ["decode_frames", "stimulus_features"]


def decode_frames(blob: bytes) -> NDArray[np.float64]:
    """A stimulus's ``.npy`` bytes back into its (T, 16, 3) float64 array (no pickles allowed)."""
    frames: NDArray[np.float64] = np.load(io.BytesIO(blob), allow_pickle=False)
    return frames


def stimulus_features(
    factory: sessionmaker[Session],
    stimuli: Sequence[StimulusRow],
    *,
    progress: Callable[[float], None] | None = None,
) -> NDArray[np.float64]:
    """The (len(stimuli), 29) feature matrix, reading the cache and filling what is missing.

    Missing vectors are computed outside any transaction and stored afterwards in one short
    write, so a long computation never holds SQLite's write lock.
    """
    with session_scope(factory, write=False) as session:
        cached = cached_features(session, [s.id for s in stimuli], FEATURE_VERSION)
    matrix = np.empty((len(stimuli), len(FEATURE_NAMES)), dtype=np.float64)
    fresh: dict[int, list[float]] = {}
    missing = [i for i, s in enumerate(stimuli) if s.id not in cached]
    for i, stimulus in enumerate(stimuli):
        if stimulus.id in cached:
            matrix[i] = cached[stimulus.id]
    for done, i in enumerate(missing, start=1):
        stimulus = stimuli[i]
        matrix[i] = features_from_frames(decode_frames(stimulus.frames), stimulus.fps)
        fresh[stimulus.id] = [float(v) for v in matrix[i]]
        if progress is not None:
            progress(done / len(missing))
    if fresh:
        with session_scope(factory) as session:
            store_features(session, fresh, FEATURE_VERSION)
    return matrix
