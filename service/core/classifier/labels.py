"""The dominance level names and their fixed display order (METHOD.md section 2).

Confusion matrices and tables always use these orders, from most submissive to most dominant,
rather than scikit-learn's alphabetical ``classes_`` order.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "LEVEL3_OF_LEVEL5",
    "LEVELS3",
    "LEVELS5",
    "level_order_for",
    "to_level3",
]

LEVELS5: tuple[str, ...] = ("HS", "S", "N", "D", "HD")
LEVELS3: tuple[str, ...] = ("S", "N", "D")
# METHOD.md section 2: S = HS + S, N, D = D + HD.
LEVEL3_OF_LEVEL5: dict[str, str] = {"HS": "S", "S": "S", "N": "N", "D": "D", "HD": "D"}


def to_level3(levels5: ArrayLike) -> NDArray[np.str_]:
    """Map five-level labels to the three levels (HS, S -> S; N -> N; D, HD -> D).

    Raises
    ------
    ValueError
        If a label is not one of HS, S, N, D, HD; the message names the first offender.
    """
    labels = np.asarray(levels5).astype(str)
    unknown = sorted(set(labels.tolist()) - set(LEVELS5))
    if unknown:
        raise ValueError(f"labels {unknown} are not five-level labels; expected one of {LEVELS5}")
    return np.array([LEVEL3_OF_LEVEL5[label] for label in labels.tolist()], dtype=str)


def level_order_for(labels: Iterable[object]) -> tuple[str, ...] | tuple[object, ...]:
    """The fixed order to show ``labels`` in.

    The three levels if every label is S, N or D; the five levels if every label is one of
    HS, S, N, D, HD; otherwise the sorted distinct labels (scikit-learn's order). Pass the
    order explicitly where five-level labels might happen to use only S, N and D.
    """
    present = set(labels)
    if present and present <= set(LEVELS3):
        return LEVELS3
    if present and present <= set(LEVELS5):
        return LEVELS5
    ordered: Sequence[object] = sorted(present, key=str)
    return tuple(ordered)
