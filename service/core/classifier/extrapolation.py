"""Which features of a gait lie outside the classifier's training range, in words.

The paper's classifier (METHOD.md section 4) scales each feature to [-1, 1] by the training
range and does not clip: a gait far outside that range gets RBF kernel values near 0 against
every support vector, so its answer rests on little more than the SVM's intercepts. The answer
is still given (paper mode); these warnings let a caller say how much it extrapolates.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["EXTRAPOLATION_LIMIT", "range_warnings"]

# |x'| beyond this is reported: the value lies more than a quarter of the training range beyond
# the range's nearer end (the ends scale to -1 and 1).
EXTRAPOLATION_LIMIT: Final = 1.5


def range_warnings(
    classifier: Any,
    X: ArrayLike,
    feature_names: Sequence[str],
    *,
    limit: float = EXTRAPOLATION_LIMIT,
) -> list[list[str]]:
    """One list of warnings per gait, a line per feature whose scaled |x'| exceeds ``limit``.

    Parameters
    ----------
    classifier : DominanceClassifier
        Fitted; its ``extrapolation`` and ``scaler_`` (``data_min_``, ``data_max_``) are used.
    X : array_like, shape (n_gaits, n_features)
        Feature vectors in the classifier's feature order.
    feature_names : sequence of str
        ``n_features`` names, for the messages.
    limit : float, default=1.5
        Report |x'| > limit; 1 is the training range's edge. Must be >= 1.

    Returns
    -------
    list of list of str
        Per gait, the offending features ordered from the farthest out, each as
        ``"feature jerk_head = 512.3 is outside the training range [50.8, 248.7]
        (scaled +4.17, where the range scales to [-1, 1])"``; empty when all are within.
    """
    if isinstance(limit, bool) or not isinstance(limit, int | float) or not limit >= 1.0:
        raise ValueError(f"limit is {limit!r}; expected a number >= 1 (1 = the range's edge)")
    values = np.atleast_2d(np.asarray(X, dtype=np.float64))
    extent = classifier.extrapolation(values)
    if len(feature_names) != extent.shape[1]:
        raise ValueError(
            f"feature_names has {len(feature_names)} names; the classifier has "
            f"{extent.shape[1]} features"
        )
    scaler = classifier.scaler_
    low, high = scaler.data_min_, scaler.data_max_
    signed = values * scaler.scale_ + scaler.min_
    warnings: list[list[str]] = []
    for row in range(values.shape[0]):
        outside = np.flatnonzero(extent[row] > limit)
        ordered = outside[np.argsort(-extent[row, outside], kind="stable")]
        warnings.append(
            [
                f"feature {feature_names[j]} = {values[row, j]:.4g} is outside the training "
                f"range [{low[j]:.4g}, {high[j]:.4g}] (scaled {signed[row, j]:+.2f}, where the "
                "range scales to [-1, 1])"
                for j in ordered
            ]
        )
    return warnings
