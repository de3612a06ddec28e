"""Units: explicit choices, the standing-height rule and its refusal."""

from __future__ import annotations

import numpy as np
import pytest

from service.core.gait.gait import JOINT_INDEX
from service.core.gait.units import (
    CGSPEED_METRES_PER_UNIT,
    UnitChoice,
    UnitsError,
    detect_units,
    resolve_units,
    standing_height,
)


def _figure(height: float, n_frames: int = 5) -> np.ndarray:
    """Frames whose head is ``height`` above the lower foot (the other foot 10 % higher)."""
    frames = np.zeros((n_frames, 16, 3))
    frames[:, JOINT_INDEX["head"], 1] = height + 0.3 * height
    frames[:, JOINT_INDEX["left_foot"], 1] = 0.3 * height
    frames[:, JOINT_INDEX["right_foot"], 1] = 0.4 * height
    return frames


@pytest.mark.parametrize(
    ("units", "factor", "rule"),
    [
        ("m", 1.0, "given: m"),
        ("CM", 0.01, "given: cm"),
        ("mm", 0.001, "given: mm"),
        ("in", 0.0254, "given: in"),
        ("ft", 0.3048, "given: ft"),
        ("0.056444", 0.056444, "given factor 0.056444 m/unit"),
        (2, 2.0, "given factor 2 m/unit"),
        (0.5, 0.5, "given factor 0.5 m/unit"),
    ],
)
def test_explicit_units(units: str | float, factor: float, rule: str) -> None:
    assert resolve_units(units) == UnitChoice(factor, rule)


def test_auto_resolves_to_none() -> None:
    assert resolve_units("auto") is None
    assert resolve_units(" Auto ") is None


@pytest.mark.parametrize(
    ("units", "message"),
    [
        ("furlong", r"units is 'furlong'; expected auto, one of m, cm, mm, in, ft, or a number"),
        ("-1", r"units factor is -1.0; expected a positive number"),
        (0, r"units factor is 0.0; expected a positive"),
        (float("nan"), r"units factor is nan"),
        ("inf", r"units factor is inf"),
        (True, r"units is True"),
    ],
)
def test_bad_units_are_refused(units: str | float, message: str) -> None:
    with pytest.raises(UnitsError, match=message):
        resolve_units(units)


def test_standing_height_is_head_above_the_lower_foot() -> None:
    frames = _figure(1.7)
    assert standing_height(frames) == pytest.approx(1.7)
    frames[0, JOINT_INDEX["head"], 1] = 100.0  # one wild frame does not move the median
    assert standing_height(frames) == pytest.approx(1.7)


@pytest.mark.parametrize(
    ("height_m", "unit", "factor"),
    [
        (1.75, "m", 1.0),
        (1.24, "cm", 0.01),
        (2.2, "cm", 0.01),
        (1.43, "in", 0.0254),
        (1.0, "m", 1.0),
    ],
)
def test_detects_the_unit_that_gives_a_human_height(
    height_m: float, unit: str, factor: float
) -> None:
    choice = detect_units(_figure(height_m / factor))
    assert choice.metres_per_unit == factor
    assert f"in {unit}," in choice.rule
    assert f"{height_m:.3g} m" in choice.rule


def test_cgspeed_unit_only_for_a_cgspeed_rig() -> None:
    frames = _figure(1.21 / CGSPEED_METRES_PER_UNIT)  # 21.4 units: no m, cm or in fits
    with pytest.raises(UnitsError, match=r"21\.44 file units.*pass --units m\|cm\|in\|FACTOR"):
        detect_units(frames)
    choice = detect_units(frames, cgspeed_candidate=True)
    assert choice.metres_per_unit == CGSPEED_METRES_PER_UNIT
    assert "cgspeed" in choice.rule


def test_no_candidate_lists_what_each_would_give() -> None:
    with pytest.raises(UnitsError) as info:
        detect_units(_figure(5000.0))
    assert "m -> 5e+03 m, cm -> 50 m, in -> 127 m" in str(info.value)
