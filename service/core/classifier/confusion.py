"""Confusion matrices in the fixed level order (rows: true level, columns: predicted level)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["confusion_counts", "confusion_to_json", "row_normalised"]


def confusion_counts(
    true_codes: ArrayLike, predicted_codes: ArrayLike, n_labels: int
) -> NDArray[np.int64]:
    """Counts C[i, j] = number of gaits with true label i predicted as label j.

    Parameters
    ----------
    true_codes, predicted_codes : array_like of int, same shape
        Label indices in ``0 .. n_labels - 1``.
    n_labels : int

    Returns
    -------
    ndarray of int64, shape (n_labels, n_labels)
    """
    true = np.asarray(true_codes, dtype=np.intp).ravel()
    predicted = np.asarray(predicted_codes, dtype=np.intp).ravel()
    if true.shape != predicted.shape:
        raise ValueError(
            f"true labels have shape {true.shape} but predictions {predicted.shape}; "
            "expected the same shape"
        )
    flat = np.bincount(true * n_labels + predicted, minlength=n_labels * n_labels)
    return flat.reshape(n_labels, n_labels).astype(np.int64)


def row_normalised(counts: NDArray[np.int64]) -> NDArray[np.float64]:
    """Each row divided by its sum (the share of each true level predicted as each level).

    Rows of a level that never occurs stay all zero instead of becoming NaN.
    """
    totals = counts.sum(axis=1, keepdims=True).astype(np.float64)
    return np.divide(counts, totals, out=np.zeros(counts.shape, dtype=np.float64), where=totals > 0)


def confusion_to_json(counts: NDArray[np.int64], labels: Sequence[object]) -> dict[str, object]:
    """``{"labels": [...], "counts": [[...]]}``; rows are true and columns predicted levels."""
    return {"labels": [str(label) for label in labels], "counts": counts.astype(int).tolist()}
