"""Adjective correlations and the principal components of the per-gait means (METHOD.md §2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.analysis.items import ITEM_INDEX, ITEMS

__all__ = ["PrincipalComponents", "adjective_correlations", "principal_components"]

N_ITEMS = len(ITEMS)
DOMINANT = ITEM_INDEX["dominant"]


def _check_means(means: NDArray[np.float64]) -> NDArray[np.float64]:
    array = np.asarray(means, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != N_ITEMS:
        raise ValueError(
            f"means has shape {array.shape}; expected (gaits, {N_ITEMS}) in the order {ITEMS}"
        )
    if not np.isfinite(array).all():
        raise ValueError("means contains NaN or infinite values; expected finite per-gait means")
    return array


def adjective_correlations(means: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pearson correlations of the four per-gait mean columns.

    Parameters
    ----------
    means : ndarray, shape (N, 4)
        Per-gait means in ``ITEMS`` order.

    Returns
    -------
    ndarray, shape (4, 4)
        ``C[a, b] = sum_i (x_ia - xbar_a)(x_ib - xbar_b) / sqrt(S_aa S_bb)``; NaN in the rows and
        columns of a constant item (undefined), 1 on the diagonal otherwise.

    Notes
    -----
    Paper, section 3.3 and Table 1 (|r| 0.87..0.94, positive within {dominant, confident} and
    within {submissive, withdrawn}, negative across).
    """
    array = _check_means(means)
    centred = array - array.mean(axis=0)
    products = centred.T @ centred
    scale = np.sqrt(np.diag(products))
    outer = np.outer(scale, scale)
    out = np.full((N_ITEMS, N_ITEMS), np.nan)
    np.divide(products, outer, out=out, where=outer > 0)
    out = np.clip(out, -1.0, 1.0)
    for a in np.flatnonzero(scale > 0):
        out[a, a] = 1.0  # exactly, not 1 - 1e-16
    return out


@dataclass(frozen=True, eq=False)
class PrincipalComponents:
    """``components[k]``: the k-th principal axis (unit length, loadings in ``ITEMS`` order);
    ``explained_variance[k]``: its variance (ddof=1); ``explained_variance_ratio[k]``: its share."""

    components: NDArray[np.float64]
    explained_variance: NDArray[np.float64]
    explained_variance_ratio: NDArray[np.float64]

    @property
    def first(self) -> NDArray[np.float64]:
        return self.components[0]


def principal_components(means: NDArray[np.float64]) -> PrincipalComponents:
    """PCA of the per-gait means: centred, not scaled, by singular value decomposition.

    Parameters
    ----------
    means : ndarray, shape (N, 4)
        Per-gait means in ``ITEMS`` order, N >= 2, not all rows equal.

    Returns
    -------
    PrincipalComponents
        Four components, each oriented so that its *dominant* loading is positive (when that
        loading is zero, its largest-magnitude loading is made positive).

    Raises
    ------
    ValueError
        If there are fewer than two gaits or every gait has the same means (no variance).

    Notes
    -----
    METHOD.md section 2; paper, section 3.4: with ``X`` the centred N x 4 matrix and
    ``X = U S V^T``, the rows of ``V^T`` are the axes and ``S_k^2 / sum S^2`` their shares of
    variance (the paper: 93.78 % for the first, loadings dominant 0.43, confident 0.54,
    submissive -0.44, withdrawn -0.57).
    """
    array = _check_means(means)
    n = array.shape[0]
    if n < 2:
        raise ValueError(f"PCA needs at least 2 gaits; got {n}")
    centred = array - array.mean(axis=0)
    # Full V^T (4 x 4) is needed even with fewer than four gaits; U is never used, and a full
    # U would be N x N, so the full decomposition is asked for only when N < 4.
    _, singular, vt = np.linalg.svd(centred, full_matrices=n < N_ITEMS)
    power = np.zeros(N_ITEMS)
    power[: singular.shape[0]] = singular**2
    total = float(power.sum())
    if total <= 0.0:
        raise ValueError(
            f"all {n} gaits have identical mean answers; the principal components are undefined"
        )
    components = vt.copy()
    for k in range(N_ITEMS):
        row = components[k]
        pivot = row[DOMINANT] if abs(row[DOMINANT]) > 1e-12 else row[np.argmax(np.abs(row))]
        if pivot < 0:
            components[k] = -row
    return PrincipalComponents(
        components=components,
        explained_variance=power / (n - 1),
        explained_variance_ratio=power / total,
    )
