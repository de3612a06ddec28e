"""The study's four Likert items, the rating scale and the dominance levels (METHOD.md §2)."""

from __future__ import annotations

__all__ = [
    "ITEMS",
    "ITEM_INDEX",
    "LEVELS3",
    "LEVELS5",
    "PAPER_WEIGHTS",
    "RATING_MAX",
    "RATING_MIN",
    "SCALE_RANGE",
]

# The order of every per-gait vector and matrix column in the analysis (paper, Table 1 order).
ITEMS: tuple[str, ...] = ("submissive", "withdrawn", "dominant", "confident")
ITEM_INDEX: dict[str, int] = {name: i for i, name in enumerate(ITEMS)}

RATING_MIN = 1
RATING_MAX = 5
# The split-half error is reported as a percentage of this range (4 points).
SCALE_RANGE = RATING_MAX - RATING_MIN

# Paper, equation (4): the first principal component's loadings as published.
PAPER_WEIGHTS: dict[str, float] = {
    "submissive": -0.44,
    "withdrawn": -0.57,
    "dominant": 0.43,
    "confident": 0.54,
}

LEVELS5: tuple[str, ...] = ("HS", "S", "N", "D", "HD")
LEVELS3: tuple[str, ...] = ("S", "N", "D")
