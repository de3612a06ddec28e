"""Seeded, labelled feature tables shaped like the paper's (gaits x 29 features, five levels)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

LEVELS5 = ("HS", "S", "N", "D", "HD")


def make_level_table(
    sizes: tuple[int, ...] = (10, 16, 40, 16, 10),
    *,
    n_features: int = 29,
    separation: float = 0.6,
    seed: int = 0,
) -> tuple[NDArray[np.float64], NDArray[np.str_]]:
    """Gaussian clusters, one per level, centres spaced along a random direction plus noise.

    Rows are shuffled so that no code can lean on the labels arriving sorted.
    """
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=n_features)
    rows, labels = [], []
    for rank, (level, size) in enumerate(zip(LEVELS5, sizes, strict=True)):
        centre = (rank - 2) * separation * direction + rng.normal(scale=0.3, size=n_features)
        rows.append(rng.normal(loc=centre, scale=1.0, size=(size, n_features)))
        labels += [level] * size
    X = np.vstack(rows)
    y = np.array(labels)
    order = rng.permutation(len(y))
    return X[order], y[order]


@pytest.fixture(scope="module")
def level_table() -> tuple[NDArray[np.float64], NDArray[np.str_]]:
    return make_level_table()
