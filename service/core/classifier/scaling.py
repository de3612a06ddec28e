"""The classifier's min-max scaling to [-1, 1], with near-constant features treated as constant.

METHOD.md section 4 (paper, section 4.2) scales each feature by its training range,
x' = 2 (x - min) / (max - min) - 1. scikit-learn's ``MinMaxScaler`` replaces a range below ten
machine epsilons by 1, so an exactly constant feature is not divided by zero. A feature whose
values differ only by floating-point noise (1e-13 degrees, say, where the values are about 160)
passes that test and its scale becomes ~1e13: any gait that differs from the training gaits in
that feature by a fraction of a degree then lands ~1e14 from them and the RBF kernel vanishes
(QA item 1). The rule added here, an addition to the paper's mode: a feature counts as constant
when its training range is at most ``NEGLIGIBLE_RANGE * max(1, max |x|)``, and is then scaled
exactly as ``MinMaxScaler`` scales a zero range (range taken as 1: x' = 2 (x - min) - 1).
Features with a real spread are scaled bit for bit as ``MinMaxScaler`` scales them.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.preprocessing import MinMaxScaler

__all__ = ["NEGLIGIBLE_RANGE", "fit_minmax", "negligible_range", "scaled_extent"]

NEGLIGIBLE_RANGE: Final = 1e-9
_FEATURE_RANGE: Final = (-1.0, 1.0)


def negligible_range(
    data_min: NDArray[np.float64], data_max: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Per feature: is the training range negligible, so that the feature counts as constant?

    Parameters
    ----------
    data_min, data_max : ndarray, shape (n_features,)
        The training minimum and maximum of each feature.

    Returns
    -------
    ndarray of bool, shape (n_features,)
        ``max - min <= 1e-9 * max(1, |min|, |max|)``, or below scikit-learn's own ten machine
        epsilons (``_handle_zeros_in_scale``), which the first test already implies.
    """
    low = np.asarray(data_min, dtype=np.float64)
    high = np.asarray(data_max, dtype=np.float64)
    magnitude = np.maximum(1.0, np.maximum(np.abs(low), np.abs(high)))
    spread = high - low
    mask: NDArray[np.bool_] = (spread <= NEGLIGIBLE_RANGE * magnitude) | (
        spread < 10 * np.finfo(np.float64).eps
    )
    return mask


def fit_minmax(data: ArrayLike) -> MinMaxScaler:
    """A ``MinMaxScaler((-1, 1))`` fitted on ``data``, near-constant features made constant.

    Returns
    -------
    MinMaxScaler
        ``scale_`` and ``min_`` of a negligible-range feature are those scikit-learn computes
        for a zero range: scale 2 / 1 = 2, offset -1 - 2 min. ``data_range_`` keeps the
        measured range (so the rule stays visible); every other attribute is scikit-learn's.
    """
    scaler = MinMaxScaler(feature_range=_FEATURE_RANGE).fit(data)
    constant = negligible_range(scaler.data_min_, scaler.data_max_)
    if constant.any():
        width = _FEATURE_RANGE[1] - _FEATURE_RANGE[0]
        scaler.scale_[constant] = width / 1.0
        scaler.min_[constant] = _FEATURE_RANGE[0] - scaler.data_min_[constant] * (width / 1.0)
    return scaler


def scaled_extent(scaler: MinMaxScaler, data: ArrayLike) -> NDArray[np.float64]:
    """|x'| of every value after scaling: 1 at the training range's ends, > 1 outside it.

    Parameters
    ----------
    scaler : MinMaxScaler
        Fitted with ``feature_range=(-1, 1)`` (``fit_minmax``).
    data : array_like, shape (n_gaits, n_features)

    Returns
    -------
    ndarray, shape (n_gaits, n_features)
        ``|x * scale_ + min_|``; a value of 3.2 means the gait's feature lies as far beyond the
        middle of the training range as 3.2 half-ranges.
    """
    values = np.asarray(data, dtype=np.float64)
    extent: NDArray[np.float64] = np.abs(values * scaler.scale_ + scaler.min_)
    return extent
