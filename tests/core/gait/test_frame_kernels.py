"""The compiled per-frame pass equals the numpy expressions it restates, bit for bit.

``frame_kernels`` promises numpy's operation order and no fused multiply-add, so each row must be
*identical* (assert_array_equal, not allclose) to the plain whole-array numpy formula. The one
exception is the angles' arctangent, which must stay within 2 units in the last place of numpy's.
"""

from __future__ import annotations

import numpy as np
import pytest

from service.core.gait import JOINT_INDEX, Gait, GaitValidationError
from service.core.gait.features import features_from_frames
from service.core.gait.footstrikes import heading_xz
from service.core.gait.frame_kernels import (
    N_VALUE_ROWS,
    VALUE_ROWS,
    arctan2,
    finite_float64,
    frame_values,
)

J = JOINT_INDEX
MOVING = ("right_hand", "left_hand", "head", "right_foot", "left_foot")


def cross_norm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    return np.sqrt(cx * cx + cy * cy + cz * cz)


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@pytest.mark.parametrize(("n_gaits", "n_frames"), [(1, 2), (1, 3), (3, 4), (2, 57), (5, 300)])
def test_every_row_equals_its_numpy_formula(n_gaits: int, n_frames: int) -> None:
    rng = np.random.default_rng(n_gaits * 1000 + n_frames)
    # Metres-scale positions with uneven magnitudes, so any reordering would show in the bits.
    q = rng.normal(size=(16, 3, n_gaits, n_frames)) * rng.uniform(0.01, 2.0, size=(16, 3, 1, 1))
    fx, fz = heading_xz(q)
    values, speed, accel, jerk = frame_values(q, fx, fz)
    assert values.shape == (N_VALUE_ROWS, n_gaits, n_frames)

    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    along = x * fx + z * fz
    side = z * fx - x * fz
    ext = [a.max(axis=0) - a.min(axis=0) for a in (along, y, side)]
    expected = {"volume": ext[0] * ext[1] * ext[2]}
    p = {name: q[J[name]] for name in J}
    u, w = p["left_shoulder"] - p["neck"], p["right_shoulder"] - p["neck"]
    e = u - w
    head, back = p["head"] - p["neck"], p["neck"] - p["spine"]
    expected |= {
        "sin_shoulders": cross_norm(u, w),
        "area_hands_neck": cross_norm(p["right_hand"] - p["left_hand"], p["neck"] - p["left_hand"]),
        "area_feet_root": cross_norm(p["right_foot"] - p["left_foot"], p["root"] - p["left_foot"]),
        "sin_head_back": cross_norm(head, back),
        "back_horizontal": np.sqrt(back[0] * back[0] + back[2] * back[2]),
        "cos_neck": dot(u, w),
        "cos_rshoulder": -dot(w, e),
        "cos_lshoulder": dot(u, e),
        "cos_head_back": -dot(head, back),
        "back_vertical": back[1],
        "dist_rhand": np.sqrt(dot(p["right_hand"] - p["root"], p["right_hand"] - p["root"])),
        "dist_lhand": np.sqrt(dot(p["left_hand"] - p["root"], p["left_hand"] - p["root"])),
        "dist_rfoot": np.sqrt(dot(p["right_foot"] - p["root"], p["right_foot"] - p["root"])),
        "dist_lfoot": np.sqrt(dot(p["left_foot"] - p["root"], p["left_foot"] - p["root"])),
    }
    assert set(expected) == set(VALUE_ROWS)
    for name, row in VALUE_ROWS.items():
        np.testing.assert_array_equal(values[row], expected[name], err_msg=name)

    diff = np.stack([q[J[name]] for name in MOVING])
    for magnitude in (speed, accel, jerk):
        diff = np.diff(diff, axis=-1)
        expected_magnitude = np.sqrt(
            diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1] + diff[:, 2] * diff[:, 2]
        )
        assert magnitude.shape == expected_magnitude.shape
        np.testing.assert_array_equal(magnitude, expected_magnitude)


def test_two_frames_have_no_acceleration_or_jerk_samples() -> None:
    q = np.random.default_rng(1).normal(size=(16, 3, 2, 2))
    _, speed, accel, jerk = frame_values(q, *heading_xz(q))
    assert speed.shape == (5, 2, 1)
    assert accel.shape == (5, 2, 0)
    assert jerk.shape == (5, 2, 0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_finite_float64_is_numpys_conversion_and_finds_every_non_finite_value(
    dtype: type[np.floating],
) -> None:
    rng = np.random.default_rng(7)
    # Magnitudes over many orders, within float32's range: each must convert exactly.
    source = rng.normal(size=(40, 16, 3)) * 10.0 ** rng.integers(-30, 37, size=(40, 16, 3))
    source = source.astype(dtype)
    source.setflags(write=False)  # a request's frames are a read-only view of its body
    converted = finite_float64(source)
    assert converted is not None and converted.dtype == np.float64
    assert converted.flags.c_contiguous and converted.flags.writeable
    np.testing.assert_array_equal(converted, source.astype(np.float64))
    for value in (np.nan, np.inf, -np.inf):
        for index in [(0, 0, 0), (39, 15, 2), (17, 9, 1)]:
            bad = source.copy()
            bad[index] = value
            assert finite_float64(bad) is None, (value, index)


def test_known_finite_skips_only_the_finiteness_check() -> None:
    frames = np.zeros((3, 16, 3))
    frames[1, 2, 0] = np.nan
    with pytest.raises(GaitValidationError, match="non-finite value"):
        Gait(frames=frames, fps=30.0)
    # The caller vouches for the values (finite_float64 checked them): they are not looked at.
    assert Gait(frames=frames, fps=30.0, known_finite=True).n_frames == 3
    # Everything else is still checked.
    with pytest.raises(GaitValidationError, match="shape"):
        Gait(frames=np.zeros((3, 15, 3)), fps=30.0, known_finite=True)
    with pytest.raises(GaitValidationError, match="fps"):
        Gait(frames=np.zeros((3, 16, 3)), fps=0.0, known_finite=True)


def ulps_from_numpy(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    expected = np.arctan2(y, x)
    return np.abs(arctan2(y, x) - expected) / np.spacing(np.abs(expected))


def test_arctan2_is_within_two_ulps_of_numpys_over_every_magnitude() -> None:
    rng = np.random.default_rng(11)
    size = 200_000
    y = rng.normal(size=size) * 10.0 ** rng.uniform(-150, 150, size)
    x = rng.normal(size=size) * 10.0 ** rng.uniform(-150, 150, size)
    assert ulps_from_numpy(y, x).max() <= 2.0
    # Ratios around both reduction points (0.66 and tan(3 pi / 8)), in all four quadrants.
    ratios = np.concatenate(
        [np.linspace(0.5, 2.7, 50_001), np.nextafter(0.66, [0.0, 1.0]), [2.41421356237309504880]]
    )
    for sign_y in (1.0, -1.0):
        for sign_x in (1.0, -1.0):
            assert ulps_from_numpy(sign_y * ratios, sign_x * np.ones_like(ratios)).max() <= 2.0
            assert ulps_from_numpy(sign_y * np.ones_like(ratios), sign_x * ratios).max() <= 2.0


def test_arctan2_keeps_c99s_special_values() -> None:
    special = [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan]
    # Every pair: signed zeros (atan2(+-0, -0) = +-pi), infinities, NaN.
    cases = [(a, b) for a in special for b in special]
    cases += [(1e-300, 1e300), (1e300, 1e-300), (3.0, -1e-300), (-5e-324, 1.0), (2.0, 2.0)]
    y, x = (np.array(column) for column in zip(*cases, strict=True))
    got = arctan2(y, x)
    np.testing.assert_array_equal(got, np.arctan2(y, x))
    numbers = ~np.isnan(got)  # a NaN's sign means nothing
    np.testing.assert_array_equal(np.signbit(got[numbers]), np.signbit(np.arctan2(y, x)[numbers]))


def test_arctan2_checks_its_shapes() -> None:
    with pytest.raises(ValueError, match="same shape"):
        arctan2(np.zeros(3), np.zeros(4))


def test_angle_features_are_numpys_arctangent_averaged() -> None:
    # The five angle features (columns 1-5) from numpy's arctan2 of the kernels' own per-frame
    # numerators and denominators: the same to within a few units in the last place.
    rng = np.random.default_rng(5)
    frames = rng.normal(size=(2, 120, 16, 3))
    q = np.ascontiguousarray(np.moveaxis(frames, (0, 1), (2, 3)))
    values = frame_values(q, *heading_xz(q))[0]
    r = VALUE_ROWS
    sine = values[r["sin_shoulders"]]
    pairs = [
        (sine, values[r["cos_neck"]]),
        (sine, values[r["cos_rshoulder"]]),
        (sine, values[r["cos_lshoulder"]]),
        (values[r["back_horizontal"]], values[r["back_vertical"]]),
        (values[r["sin_head_back"]], values[r["cos_head_back"]]),
    ]
    expected = np.stack([np.degrees(np.arctan2(a, b)).mean(axis=1) for a, b in pairs], axis=1)
    got = features_from_frames(frames, 30.0)[:, 1:6]
    np.testing.assert_allclose(got, expected, rtol=1e-14, atol=0)
