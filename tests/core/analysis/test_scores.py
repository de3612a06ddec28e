"""Scores, normalisation and the level bounds exactly as METHOD.md writes them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.core.analysis import (
    PAPER_WEIGHTS,
    dominance_scores,
    level3,
    level5,
    levels3,
    levels5,
    normalise_scores,
)
from service.core.analysis.scores import weight_vector

BOUNDS = [
    (-1.0, "HS", "S"),
    (math.nextafter(-0.8, -1), "HS", "S"),
    (-0.8, "S", "S"),
    (math.nextafter(-0.8, 0), "S", "S"),
    (math.nextafter(-0.5, -1), "S", "S"),
    (-0.5, "N", "N"),
    (math.nextafter(-0.5, 0), "N", "N"),
    (0.0, "N", "N"),
    (math.nextafter(0.5, 0), "N", "N"),
    (0.5, "N", "N"),
    (math.nextafter(0.5, 1), "D", "D"),
    (math.nextafter(0.8, 0), "D", "D"),
    (0.8, "D", "D"),
    (math.nextafter(0.8, 1), "HD", "D"),
    (1.0, "HD", "D"),
]


@pytest.mark.parametrize(("r", "five", "three"), BOUNDS)
def test_level_bounds(r: float, five: str, three: str) -> None:
    assert level5(r) == five
    assert level3(r) == three


def test_vector_levels_agree_with_the_scalar_ones() -> None:
    r = np.array([b[0] for b in BOUNDS])
    assert levels5(r) == [b[1] for b in BOUNDS]
    assert levels3(r) == [b[2] for b in BOUNDS]


@pytest.mark.parametrize("bad", [math.nextafter(1.0, 2), -1.5, float("nan"), float("inf")])
def test_out_of_range_r_is_rejected(bad: float) -> None:
    with pytest.raises(ValueError, match="expected a normalised score in \\[-1, 1\\]"):
        level5(bad)
    with pytest.raises(ValueError, match="expected a normalised score"):
        level3(bad)


def test_normalisation_hits_the_ends_exactly() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        s = rng.normal(scale=10 ** rng.uniform(-6, 6), size=17) + rng.normal() * 1e3
        r, degenerate = normalise_scores(s)
        assert not degenerate
        assert r[np.argmin(s)] == -1.0 and r[np.argmax(s)] == 1.0
        assert r.min() >= -1.0 and r.max() <= 1.0
        assert level5(float(r.min())) == "HS" and level5(float(r.max())) == "HD"


def test_normalisation_by_hand() -> None:
    # min 1, max 5: r = 2 (s - 1) / 4 - 1 -> 1 -> -1, 2 -> -0.5, 3 -> 0, 5 -> 1
    r, _ = normalise_scores([3.0, 1.0, 2.0, 5.0])
    assert r.tolist() == [0.0, -1.0, -0.5, 1.0]


def test_equal_scores_are_documented_as_neutral() -> None:
    r, degenerate = normalise_scores([0.7, 0.7, 0.7])
    assert degenerate and r.tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="non-empty"):
        normalise_scores([])
    with pytest.raises(ValueError, match="NaN or infinite"):
        normalise_scores([1.0, float("nan")])


def test_paper_weights_and_scores() -> None:
    w = weight_vector(PAPER_WEIGHTS)
    assert w.tolist() == [-0.44, -0.57, 0.43, 0.54]
    means = np.array([[1.0, 1.0, 5.0, 5.0], [5.0, 5.0, 1.0, 1.0]])
    # 0.43*5 + 0.54*5 - 0.44 - 0.57 = 4.85 - 1.01 = 3.84; mirrored: 0.97 - 5.05 = -4.08
    assert dominance_scores(means, w).tolist() == pytest.approx([3.84, -4.08])
    with pytest.raises(ValueError, match="expected exactly submissive, withdrawn"):
        weight_vector({"dominant": 1.0})
