"""Every feature is unchanged by a turn about the vertical, a translation, and a change of units."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from service.core.gait import FEATURE_NAMES, Gait, compute_features, load_gait, synthesize_walk
from service.core.gait.synth import WalkerParams


def turned_and_moved(gait: Gait, degrees: float, shift: tuple[float, float, float]) -> Gait:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    frames = np.array(gait.frames)
    x, z = frames[..., 0].copy(), frames[..., 2].copy()
    frames[..., 0] = c * x + s * z
    frames[..., 2] = -s * x + c * z
    return Gait(frames=frames + np.asarray(shift), fps=gait.fps)


def assert_same_features(a: np.ndarray, b: np.ndarray) -> None:
    for name, x, y in zip(FEATURE_NAMES, a, b, strict=True):
        assert math.isclose(x, y, rel_tol=1e-7, abs_tol=1e-9), f"{name}: {x} != {y}"


walkers = st.builds(
    WalkerParams,
    speed=st.floats(0.5, 2.0),
    stride_length=st.floats(0.6, 1.8),
    trunk_lean_deg=st.floats(-5.0, 30.0),
    head_pitch_deg=st.floats(-10.0, 40.0),
    arm_swing_deg=st.floats(0.0, 40.0),
    noise_sd=st.floats(0.0, 0.01),
    heading_deg=st.floats(-180.0, 180.0),
)


@settings(max_examples=25, deadline=None)
@given(
    params=walkers,
    degrees=st.floats(-360.0, 360.0),
    shift=st.tuples(st.floats(-50.0, 50.0), st.floats(-2.0, 2.0), st.floats(-50.0, 50.0)),
    n_frames=st.integers(2, 160),
    seed=st.integers(0, 2**16),
)
def test_turning_about_the_vertical_and_translating_changes_nothing(
    params: WalkerParams,
    degrees: float,
    shift: tuple[float, float, float],
    n_frames: int,
    seed: int,
) -> None:
    gait = synthesize_walk(params, n_frames=n_frames, seed=seed)
    moved = turned_and_moved(gait, degrees, shift)
    assert_same_features(compute_features(gait), compute_features(moved))


def test_the_same_walk_in_centimetres_gives_the_same_features(tmp_path: Path) -> None:
    gait = synthesize_walk(WalkerParams(noise_sd=0.004, heading_deg=25.0), n_frames=120)
    path = tmp_path / "walk_cm.json"
    path.write_text(json.dumps({"fps": gait.fps, "joints": (gait.frames * 100.0).tolist()}))
    loaded = load_gait(path, units="cm")
    assert_same_features(compute_features(gait), compute_features(loaded))
    # ...and without the unit, the lengths come out 100 times larger: the test can fail.
    raw = compute_features(Gait(frames=gait.frames * 100.0, fps=gait.fps))
    assert raw[FEATURE_NAMES.index("stride_length")] > 50.0


@settings(max_examples=40, deadline=None)
@given(
    frames=arrays(
        np.float64,
        st.tuples(st.integers(2, 90), st.just(16), st.just(3)),
        elements=st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False),
    ),
    fps=st.sampled_from([1.0, 7.5, 24.0, 30.0, 120.0, 1000.0]),
)
def test_any_valid_gait_gives_finite_features_without_warnings(
    frames: np.ndarray, fps: float
) -> None:
    # filterwarnings=error turns any division by zero or invalid value into a failure.
    f = compute_features(Gait(frames=frames, fps=fps))
    assert f.shape == (29,)
    assert np.isfinite(f).all()
