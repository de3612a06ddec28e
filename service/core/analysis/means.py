"""Per-gait mean answers (METHOD.md section 2, "Per-gait means"), by bincount on integer codes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.analysis.items import ITEMS

__all__ = ["GaitMeans", "cell_totals", "dense_codes", "distinct_sorted", "gait_means"]

N_ITEMS = len(ITEMS)


def distinct_sorted(codes: NDArray[np.int64]) -> NDArray[np.int64]:
    """The distinct values of ``codes``, sorted.

    ``np.sort`` plus a neighbour comparison; numpy 2.4's hash-based ``np.unique`` took seconds
    on a million distinct integers here, this takes tens of milliseconds.
    """
    ordered = np.sort(codes)
    if ordered.shape[0] < 2:
        return ordered
    keep = np.empty(ordered.shape[0], dtype=bool)
    keep[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=keep[1:])
    return ordered[keep]


def dense_codes(codes: NDArray[np.int64], size: int) -> tuple[int, NDArray[np.int64]]:
    """Renumber codes in 0..size-1 to 0..k-1 (k = how many occur), keeping their order."""
    present = np.bincount(codes, minlength=size) > 0
    renumber = np.cumsum(present) - 1
    return int(present.sum()), renumber[codes]


def cell_totals(
    gait: NDArray[np.int64],
    item: NDArray[np.int8],
    rating: NDArray[np.int8],
    n_gaits: int,
    weights: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Count and sum of the answers per (gait, item) cell, each of shape (n_gaits, 4).

    ``weights`` (0/1 per answer) restricts both to a subset of the answers without copying them.
    """
    cell = gait * N_ITEMS + item
    size = n_gaits * N_ITEMS
    values = rating.astype(np.float64)
    if weights is None:
        counts = np.bincount(cell, minlength=size).astype(np.float64)
        sums = np.bincount(cell, weights=values, minlength=size).astype(np.float64, copy=False)
    else:
        counts = np.bincount(cell, weights=weights, minlength=size).astype(np.float64, copy=False)
        sums = np.bincount(cell, weights=values * weights, minlength=size).astype(
            np.float64, copy=False
        )
    return counts.reshape(n_gaits, N_ITEMS), sums.reshape(n_gaits, N_ITEMS)


@dataclass(frozen=True, eq=False)
class GaitMeans:
    """``means[i, a]``: the mean answer to item ``ITEMS[a]`` for gait ``i`` (NaN when none);
    ``counts[i, a]``: how many answers; ``n_raters[i]``: distinct participants who rated gait i."""

    means: NDArray[np.float64]
    counts: NDArray[np.float64]
    n_raters: NDArray[np.int64]


def gait_means(
    participant: NDArray[np.int64],
    gait: NDArray[np.int64],
    item: NDArray[np.int8],
    rating: NDArray[np.int8],
    n_gaits: int,
) -> GaitMeans:
    """Per-gait means of each item over the participants who rated the gait.

    Notes
    -----
    Paper, section 3.3: ``r_i^adj = (1 / n_p) sum_j r_{i,j}^adj``, with ``n_p`` the number of
    answers to ``adj`` for gait ``i`` (crowdsourced designs are incomplete: each participant
    rates a subset).
    """
    counts, sums = cell_totals(gait, item, rating, n_gaits)
    means = np.full_like(sums, np.nan)
    np.divide(sums, counts, out=means, where=counts > 0)
    pairs = distinct_sorted(participant * max(n_gaits, 1) + gait)
    n_raters = np.bincount(pairs % max(n_gaits, 1), minlength=n_gaits).astype(np.int64)
    return GaitMeans(means=means, counts=counts, n_raters=n_raters)
