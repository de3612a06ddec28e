"""Length units: every gait leaves the importers in metres (METHOD.md section 1).

``units`` is ``"auto"``, a unit name (``m``, ``cm``, ``mm``, ``in``, ``ft``) or a positive number
of metres per file unit (``FACTOR``, given as a number or a numeric string such as ``"0.056444"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.core.gait.gait import JOINT_INDEX, GaitValidationError

__all__ = [
    "CGSPEED_METRES_PER_UNIT",
    "HUMAN_HEIGHT_RANGE_M",
    "UNIT_FACTORS",
    "UnitChoice",
    "UnitsError",
    "detect_units",
    "resolve_units",
    "standing_height",
]

UNIT_FACTORS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
# The cgspeed conversion of the CMU database scales its skeletons by this many metres per unit.
CGSPEED_METRES_PER_UNIT = 0.056444
# Head joint above the lowest ankle, standing: a small adult's ~1.0 m to a very tall one's 2.3 m.
HUMAN_HEIGHT_RANGE_M = (1.0, 2.3)


class UnitsError(GaitValidationError):
    """The unit is malformed or cannot be decided; the message says what to pass instead."""


@dataclass(frozen=True)
class UnitChoice:
    """A decided unit: metres per file unit and the rule that decided it (kept in metadata)."""

    metres_per_unit: float
    rule: str


def resolve_units(units: str | float) -> UnitChoice | None:
    """An explicit unit as a ``UnitChoice``; ``None`` for ``"auto"``.

    Raises
    ------
    UnitsError
        For an unknown name or a factor that is not a positive finite number.
    """
    if isinstance(units, bool):
        raise UnitsError(
            f"units is {units!r}; expected auto, {', '.join(UNIT_FACTORS)} or a factor"
        )
    if isinstance(units, int | float):
        factor = float(units)
        rule = f"given factor {factor:g} m/unit"
    else:
        text = str(units).strip()
        if text.lower() == "auto":
            return None
        if text.lower() in UNIT_FACTORS:
            name = text.lower()
            return UnitChoice(UNIT_FACTORS[name], f"given: {name}")
        try:
            factor = float(text)
        except ValueError:
            raise UnitsError(
                f"units is {units!r}; expected auto, one of {', '.join(UNIT_FACTORS)}, "
                "or a number of metres per unit such as 0.056444"
            ) from None
        rule = f"given factor {factor:g} m/unit"
    if not np.isfinite(factor) or factor <= 0:
        raise UnitsError(
            f"units factor is {factor!r}; expected a positive number of metres per unit"
        )
    return UnitChoice(factor, rule)


def standing_height(frames: NDArray[np.float64]) -> float:
    """Median over frames of head height above the lower foot, in the frames' own units.

    Parameters
    ----------
    frames : ndarray, shape (T, 16, 3)
        Canonical joints, y up, in any unit.

    Notes
    -----
    ``h_t = y_head(t) - min(y_left_foot(t), y_right_foot(t))`` and ``h = median_t h_t``. The
    median over all frames ignores a stray T-pose frame or a short crouch. The head joint is the
    base of the skull in most rigs, so this is a little below stature; that is what the human
    range ``HUMAN_HEIGHT_RANGE_M`` is set for.
    """
    head = frames[:, JOINT_INDEX["head"], 1]
    feet = np.minimum(
        frames[:, JOINT_INDEX["left_foot"], 1], frames[:, JOINT_INDEX["right_foot"], 1]
    )
    return float(np.median(head - feet))


def detect_units(frames: NDArray[np.float64], *, cgspeed_candidate: bool = False) -> UnitChoice:
    """Decide metres per unit from the standing height of a skeleton in file units.

    Parameters
    ----------
    frames : ndarray, shape (T, 16, 3)
        Canonical joints in file units.
    cgspeed_candidate : bool
        Also try the CMU cgspeed unit (0.056444 m); the loader sets it when the joint names are
        those of the cgspeed CMU rig.

    Returns
    -------
    UnitChoice

    Raises
    ------
    UnitsError
        When no candidate puts the height in the human range; the message gives the height in
        file units and asks for ``--units``.

    Notes
    -----
    The rule: with ``h`` the ``standing_height`` in file units, try the factors m (1), cm
    (0.01), in (0.0254) and, for a cgspeed rig, 0.056444 in this order, and take the first
    with ``1.0 <= h * factor <= 2.3`` metres. The m, cm and in windows do not overlap
    (inches cover 39-91 units, centimetres 100-230), so the order only matters between inches
    and the cgspeed unit (17.7-40.7 units), where inches win unless the rig is cgspeed's.
    """
    height = standing_height(frames)
    low, high = HUMAN_HEIGHT_RANGE_M
    candidates = [("m", 1.0), ("cm", 0.01), ("in", 0.0254)]
    if cgspeed_candidate:
        candidates.insert(0, ("cgspeed CMU unit", CGSPEED_METRES_PER_UNIT))
    for name, factor in candidates:
        if low <= height * factor <= high:
            return UnitChoice(
                factor,
                f"auto: standing height {height:.4g} units is {height * factor:.3g} m in {name}, "
                f"within the human {low:g}-{high:g} m",
            )
    tried = ", ".join(f"{name} -> {height * factor:.3g} m" for name, factor in candidates)
    raise UnitsError(
        f"cannot decide the unit: the standing height (head above the lower foot) is "
        f"{height:.4g} file units, and no candidate puts it within {low:g}-{high:g} m ({tried}); "
        "pass --units m|cm|in|FACTOR"
    )
