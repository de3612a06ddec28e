"""Dominance scores, their normalisation to [-1, 1], the five and three levels (METHOD.md §2)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.core.analysis.items import ITEMS

__all__ = [
    "dominance_scores",
    "level3",
    "level5",
    "levels3",
    "levels5",
    "normalise_scores",
    "weight_vector",
]


def weight_vector(weights: Mapping[str, float]) -> NDArray[np.float64]:
    """The weights of ``weights`` (one per item name) as a vector in ``ITEMS`` order."""
    unknown = sorted(set(weights) - set(ITEMS))
    missing = [name for name in ITEMS if name not in weights]
    if unknown or missing:
        raise ValueError(
            f"weights has items {sorted(weights)}; expected exactly {', '.join(ITEMS)}"
        )
    vector = np.array([float(weights[name]) for name in ITEMS])
    if not np.isfinite(vector).all():
        raise ValueError(f"weights {dict(weights)} contain a non-finite value")
    return vector


def dominance_scores(
    means: NDArray[np.float64], weights: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``s_i = sum_adj w[adj] m[adj, i]`` (paper, equation 4), for means of shape (N, 4)."""
    return np.asarray(means, dtype=np.float64) @ np.asarray(weights, dtype=np.float64)


def normalise_scores(scores: ArrayLike) -> tuple[NDArray[np.float64], bool]:
    """Normalise scores over the gaits of the analysis to [-1, 1].

    Parameters
    ----------
    scores : array_like, shape (N,)
        Finite dominance scores, N >= 1.

    Returns
    -------
    r : ndarray, shape (N,)
        ``r_i = 2 (s_i - min s) / (max s - min s) - 1``; the lowest score maps to exactly -1 and
        the highest to exactly 1.
    degenerate : bool
        True when every score is equal (to within 1e-12 of their magnitude): the normalisation
        is then undefined and every r is set to 0, the neutral level (documented choice; the
        analysis reports it as a warning).

    Notes
    -----
    Paper, section 3.4: "-1 denoting the minimum observed value and 1 denoting the maximum".
    ``(max - min) / (max - min)`` is exactly 1 in IEEE arithmetic, and rounding is monotonic, so
    the formula itself stays within [-1, 1]; the extremes are also set explicitly.
    """
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 1 or s.shape[0] == 0:
        raise ValueError(f"scores has shape {s.shape}; expected a non-empty 1-D array")
    if not np.isfinite(s).all():
        raise ValueError("scores contain NaN or infinite values; expected finite scores")
    low, high = float(s.min()), float(s.max())
    spread = high - low
    if spread <= 1e-12 * max(1.0, abs(low), abs(high)):
        return np.zeros_like(s), True
    r = np.clip(2.0 * (s - low) / spread - 1.0, -1.0, 1.0)
    r[s == low] = -1.0
    r[s == high] = 1.0
    return r, False


def _check_r(r: float) -> float:
    value = float(r)
    if not math.isfinite(value) or not -1.0 <= value <= 1.0:
        raise ValueError(f"r is {r!r}; expected a normalised score in [-1, 1]")
    return value


def level5(r: float) -> str:
    """The five-level label of a normalised score.

    HS if -1 <= r < -0.8; S if -0.8 <= r < -0.5; N if -0.5 <= r <= 0.5; D if 0.5 < r <= 0.8;
    HD if 0.8 < r <= 1 (METHOD.md section 2, bounds inclusive exactly as written).

    Raises
    ------
    ValueError
        If r is not a finite number in [-1, 1].
    """
    value = _check_r(r)
    if value < -0.8:
        return "HS"
    if value < -0.5:
        return "S"
    if value <= 0.5:
        return "N"
    if value <= 0.8:
        return "D"
    return "HD"


def level3(r: float) -> str:
    """The three-level label: S (HS + S) if r < -0.5, N if -0.5 <= r <= 0.5, D (D + HD) above."""
    value = _check_r(r)
    if value < -0.5:
        return "S"
    if value <= 0.5:
        return "N"
    return "D"


def levels5(r: ArrayLike) -> list[str]:
    """``level5`` of each normalised score."""
    return [level5(value) for value in np.asarray(r, dtype=np.float64).ravel().tolist()]


def levels3(r: ArrayLike) -> list[str]:
    """``level3`` of each normalised score."""
    return [level3(value) for value in np.asarray(r, dtype=np.float64).ravel().tolist()]
