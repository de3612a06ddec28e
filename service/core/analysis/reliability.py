"""Split-half reliability of the perception study (METHOD.md section 2; paper, section 3.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from service.core.analysis.items import ITEMS, SCALE_RANGE
from service.core.analysis.means import dense_codes

__all__ = ["SplitHalfResult", "half_errors", "pearson", "spearman_brown", "split_half"]

N_ITEMS = len(ITEMS)
# Fewer gaits than this in both halves leave a split-half correlation meaningless.
MIN_GAITS_FOR_CORRELATION = 3
# Splits evaluated per sparse product; bounds the dense participants x batch matrix.
SPLIT_BATCH = 16


def spearman_brown(r: ArrayLike) -> NDArray[np.float64]:
    """Spearman-Brown prophecy for doubling the raters: ``2 r / (1 + r)``.

    Parameters
    ----------
    r : array_like
        Correlations between the two halves' means, in [-1, 1].

    Returns
    -------
    ndarray
        The corrected coefficient; NaN where ``r`` is NaN or ``r == -1`` (undefined).

    Notes
    -----
    Split-half reliability with half the raters underestimates the reliability of the means of
    all raters; the correction estimates the latter (Spearman 1910, Brown 1910).
    """
    values = np.asarray(r, dtype=np.float64)
    out = np.full(values.shape, np.nan)
    ok = np.isfinite(values) & (values > -1.0)
    np.divide(2.0 * values, 1.0 + values, out=out, where=ok)
    return out


def pearson(x: NDArray[np.float64], y: NDArray[np.float64]) -> float:
    """Pearson's r of two equally long vectors; NaN when either is constant or too short."""
    if x.shape[0] < 2:
        return float("nan")
    dx = x - x.mean()
    dy = y - y.mean()
    denominator = float(np.sqrt(np.dot(dx, dx) * np.dot(dy, dy)))
    if denominator == 0.0:
        return float("nan")
    return float(np.clip(np.dot(dx, dy) / denominator, -1.0, 1.0))


def half_errors(
    counts1: NDArray[np.float64],
    sums1: NDArray[np.float64],
    counts2: NDArray[np.float64],
    sums2: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-item mean absolute difference of the halves' means, and their correlation.

    Returns
    -------
    errors : ndarray, shape (4,)
        ``e[adj] = (1/N) sum_i |m1[adj,i] - m2[adj,i]|`` over the N gaits rated in both halves
        (NaN when there are none), in rating points.
    correlations : ndarray, shape (4,)
        Pearson's r between ``m1[adj]`` and ``m2[adj]`` over the same gaits (NaN with fewer than
        three gaits or a constant half).
    """
    errors = np.full(N_ITEMS, np.nan)
    correlations = np.full(N_ITEMS, np.nan)
    both = (counts1 > 0) & (counts2 > 0)
    for a in range(N_ITEMS):
        rows = both[:, a]
        n = int(rows.sum())
        if n == 0:
            continue
        m1 = sums1[rows, a] / counts1[rows, a]
        m2 = sums2[rows, a] / counts2[rows, a]
        errors[a] = float(np.mean(np.abs(m1 - m2)))
        if n >= MIN_GAITS_FOR_CORRELATION:
            correlations[a] = pearson(m1, m2)
    return errors, correlations


def _nanmean(values: NDArray[np.float64], axis: int | None = None) -> NDArray[np.float64]:
    """Mean of the finite values (NaN where there are none), without numpy's RuntimeWarning."""
    finite = np.isfinite(values)
    count = finite.sum(axis=axis)
    total = np.where(finite, values, 0.0).sum(axis=axis)
    return np.divide(total, count, out=np.full(np.shape(total), np.nan), where=count > 0)


@dataclass(frozen=True, eq=False)
class SplitHalfResult:
    """Split-half figures over ``n_splits`` seeded random splits of the participants.

    ``per_split_error_percent[k]`` is split k's error (the paper's figure for that split);
    ``single_split_error_percent`` is split 0's, the paper's one-split figure; ``error_percent``
    and ``error_percent_sd`` (ddof=1; NaN for one split) summarise all of them;
    ``spearman_brown[adj]`` is the mean over the splits of ``2 r_k / (1 + r_k)``.
    """

    n_splits: int
    seed: int
    n_participants: int
    per_split_error_percent: NDArray[np.float64]
    error_percent_per_item: NDArray[np.float64]
    spearman_brown: NDArray[np.float64]
    half_correlation: NDArray[np.float64]

    @property
    def single_split_error_percent(self) -> float:
        return float(self.per_split_error_percent[0])

    @property
    def error_percent(self) -> float:
        return float(_nanmean(self.per_split_error_percent))

    @property
    def error_percent_sd(self) -> float:
        values = self.per_split_error_percent[np.isfinite(self.per_split_error_percent)]
        if values.shape[0] < 2:
            return float("nan")
        return float(np.std(values, ddof=1))


def split_half(
    participant: NDArray[np.int64],
    gait: NDArray[np.int64],
    item: NDArray[np.int8],
    rating: NDArray[np.int8],
    *,
    n_gaits: int,
    splits: int = 100,
    seed: int = 0,
) -> SplitHalfResult:
    """Split-half reliability of the per-gait means, repeated over seeded random splits.

    Parameters
    ----------
    participant, gait, item, rating : ndarray, shape (n,)
        The analysed answers (codes as in ``RatingsTable``). Participant codes may be sparse.
    n_gaits : int
        Number of gait codes.
    splits : int, default 100
        Number of random splits K (>= 1).
    seed : int, default 0
        Seeds ``numpy.random.default_rng``; split k uses the k-th permutation drawn from it.

    Returns
    -------
    SplitHalfResult

    Raises
    ------
    ValueError
        If ``splits < 1`` or there are fewer than two participants.

    Notes
    -----
    METHOD.md section 2 and paper, section 3.3 (after Kleinsmith et al. 2013): shuffle the
    participants, P1 = the first floor(P/2), P2 = the rest (one more when P is odd). For each
    item and gait rated in both halves, m1 and m2 are the halves' mean answers and
    ``e[adj] = (1/N) sum_i |m1[adj,i] - m2[adj,i]|``; the split's error is
    ``100 * mean_adj(e[adj]) / 4`` percent of the 1..5 scale's range (the paper: 7.09 % from one
    split). Per item the Pearson r of m1 and m2 over the same gaits is corrected by
    Spearman-Brown, ``2r/(1+r)``, and averaged over the splits (an addition).
    """
    if splits < 1:
        raise ValueError(f"splits is {splits}; expected at least 1")
    n_people, dense = dense_codes(
        participant, int(participant.max()) + 1 if participant.size else 0
    )
    if n_people < 2:
        raise ValueError(f"split-half reliability needs at least 2 participants; got {n_people}")
    cell = gait * N_ITEMS + item
    size = n_gaits * N_ITEMS
    values = rating.astype(np.float64)
    # Cell x participant matrices of answer sums and counts: the halves' totals of a batch of
    # splits are then one sparse-times-dense product each (nnz x batch multiply-adds in C),
    # instead of a pass over every answer per split.
    by_sum = sparse.csr_matrix((values, (cell, dense)), shape=(size, n_people))
    by_count = sparse.csr_matrix((np.ones_like(values), (cell, dense)), shape=(size, n_people))
    counts = np.asarray(by_count.sum(axis=1)).ravel()
    sums = np.asarray(by_sum.sum(axis=1)).ravel()
    rng = np.random.default_rng(seed)
    errors = np.empty((splits, N_ITEMS))
    correlations = np.empty((splits, N_ITEMS))
    half = n_people // 2
    for begin in range(0, splits, SPLIT_BATCH):
        batch = min(SPLIT_BATCH, splits - begin)
        in_first = np.zeros((n_people, batch))
        for b in range(batch):
            in_first[rng.permutation(n_people)[:half], b] = 1.0
        counts1 = np.asarray(by_count @ in_first)
        sums1 = np.asarray(by_sum @ in_first)
        for b in range(batch):
            # Integer-valued sums below 2^53 subtract exactly, so half 2 needs no second pass.
            errors[begin + b], correlations[begin + b] = half_errors(
                counts1[:, b].reshape(n_gaits, N_ITEMS),
                sums1[:, b].reshape(n_gaits, N_ITEMS),
                (counts - counts1[:, b]).reshape(n_gaits, N_ITEMS),
                (sums - sums1[:, b]).reshape(n_gaits, N_ITEMS),
            )
    percent = 100.0 * errors / SCALE_RANGE
    return SplitHalfResult(
        n_splits=splits,
        seed=seed,
        n_participants=n_people,
        per_split_error_percent=_nanmean(percent, axis=1),
        error_percent_per_item=_nanmean(percent, axis=0),
        spearman_brown=_nanmean(spearman_brown(correlations), axis=0),
        half_correlation=_nanmean(correlations, axis=0),
    )
