"""The synthetic walker: plausible bodies, planted feet, and each parameter moving its feature."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from service.core.gait import (
    FEATURE_NAMES,
    JOINT_INDEX,
    WalkerParams,
    compute_features,
    compute_features_many,
    detect_foot_strikes,
    feature_dict,
    random_walker_params,
    synthesize_walk,
)

J = JOINT_INDEX


def features(**changes: float) -> dict[str, float]:
    return feature_dict(synthesize_walk(WalkerParams(**changes), n_frames=240))


def segment_lengths(frames: np.ndarray, a: str, b: str) -> np.ndarray:
    return np.linalg.norm(frames[:, J[a]] - frames[:, J[b]], axis=-1)


def test_a_plausible_body() -> None:
    params = WalkerParams()
    gait = synthesize_walk(params, n_frames=300, fps=60.0)
    frames = gait.frames
    assert frames.shape == (300, 16, 3) and gait.fps == 60.0 and gait.source == "synthetic"
    assert gait.metadata["walker"] == dataclasses.asdict(params)
    h = params.body_height
    # Rigid segments keep their lengths in every frame (thigh, shank, upper arm, forearm).
    for a, b, share in (
        ("left_hip", "left_knee", 0.245),
        ("right_knee", "right_foot", 0.246),
        ("left_shoulder", "left_elbow", 0.186),
        ("right_elbow", "right_hand", 0.146),
    ):
        np.testing.assert_allclose(segment_lengths(frames, a, b), share * h, rtol=1e-9)
    y = frames[..., 1]
    assert (y[:, J["head"]] > y[:, J["neck"]]).all()
    assert (y[:, J["neck"]] > y[:, J["root"]]).all()
    assert (y[:, J["root"]] > y[:, J["left_knee"]]).all()
    assert y[:, [J["left_foot"], J["right_foot"]]].min() == pytest.approx(0.039 * h)
    # Standing-height scale: head about 0.93 h above the floor.
    assert 0.85 * h < y[:, J["head"]].max() < h
    # Knees bend forwards (towards the heading, +z by default), never backwards.
    knee_ahead = frames[:, J["left_knee"], 2] - 0.5 * (
        frames[:, J["left_hip"], 2] + frames[:, J["left_foot"], 2]
    )
    assert (knee_ahead >= -1e-9).all()


def test_feet_are_still_for_the_duty_factor_of_each_cycle() -> None:
    params = WalkerParams(duty_factor=0.6, speed=1.2, stride_length=1.2)
    gait = synthesize_walk(params, n_frames=600, fps=100.0)
    for foot in ("left_foot", "right_foot"):
        step = np.linalg.norm(np.diff(gait.joint(foot), axis=0), axis=-1)
        still = np.mean(step < 1e-12)
        assert still == pytest.approx(0.6, abs=0.02)
    # The pelvis moves at the walking speed.
    root = gait.joint("root")
    assert np.hypot(*(root[-1] - root[0])[[0, 2]]) / (599 / 100.0) == pytest.approx(1.2)


def test_half_plant_walker_gives_the_construction_stride_and_cycle() -> None:
    params = WalkerParams(duty_factor=0.5, speed=1.5, stride_length=1.5)
    f = feature_dict(synthesize_walk(params, n_frames=400, fps=100.0))
    assert f["stride_length"] == pytest.approx(1.5, rel=1e-4)
    assert f["gait_cycle_time"] == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("stride", [0.7, 1.1, 1.5, 1.9])
def test_longer_stride_gives_that_stride_length(stride: float) -> None:
    f = features(stride_length=stride, speed=1.3)
    assert f["stride_length"] == pytest.approx(stride, rel=1e-9)


@pytest.mark.parametrize(("speed", "stride"), [(0.8, 0.9), (1.3, 1.4), (1.9, 1.6)])
def test_cycle_time_is_recovered_within_5_percent_with_noise(speed: float, stride: float) -> None:
    params = WalkerParams(speed=speed, stride_length=stride, noise_sd=0.004)
    f = feature_dict(synthesize_walk(params, n_frames=300, fps=30.0, seed=5))
    assert f["gait_cycle_time"] == pytest.approx(params.cycle_time, rel=0.05)
    assert f["stride_length"] == pytest.approx(stride, rel=0.05)


def test_trunk_lean_is_angle_neck_vertical_back() -> None:
    values = [features(trunk_lean_deg=lean)["angle_neck_vertical_back"] for lean in (0, 10, 25, 40)]
    assert values == pytest.approx([0.0, 10.0, 25.0, 40.0], abs=1e-9)


def test_head_pitch_down_shrinks_angle_neck_head_back() -> None:
    values = [features(head_pitch_deg=p)["angle_neck_head_back"] for p in (0, 15, 30, 50)]
    assert values == pytest.approx([180.0, 165.0, 150.0, 130.0], abs=1e-9)


def test_wider_arm_swing_gives_faster_hands() -> None:
    # World-frame hand speed is |body velocity + swing velocity|: a swing slower than the walk
    # only modulates the forward speed (its mean stays the body's), so hand speed grows once the
    # swing is wide enough; the hands' acceleration grows with any swing.
    swings = (20.0, 30.0, 45.0, 60.0)
    for hand in ("rhand", "lhand"):
        speeds = [features(arm_swing_deg=s)[f"speed_{hand}"] for s in swings]
        assert speeds == sorted(speeds) and len(set(speeds)) == 4
        accels = [features(arm_swing_deg=s)[f"accel_{hand}"] for s in (0.0, *swings)]
        assert accels == sorted(accels) and len(set(accels)) == 5
    still = features(arm_swing_deg=0.0)
    assert still["speed_rhand"] == pytest.approx(1.3, rel=0.02)  # moving with the body
    assert features(arm_swing_deg=60.0)["speed_rhand"] > 1.5 * still["speed_rhand"]


def test_faster_walking_gives_faster_feet_at_the_walking_speed() -> None:
    for speed in (0.8, 1.3, 1.8):
        f = features(speed=speed, stride_length=1.3)
        # A foot covers the same ground as the body, still in stance and quick in swing.
        assert f["speed_lfoot"] == pytest.approx(speed, rel=0.05)
        assert f["speed_rfoot"] == pytest.approx(speed, rel=0.05)


def test_openness_widens_the_hands_and_the_box() -> None:
    closed, open_ = features(arm_abduction_deg=0.0), features(arm_abduction_deg=35.0)
    assert open_["area_hands_neck"] > 1.5 * closed["area_hands_neck"]
    assert open_["volume"] > 1.2 * closed["volume"]
    narrow, wide = features(stance_width=0.05), features(stance_width=0.35)
    assert wide["area_feet_root"] > 1.1 * narrow["area_feet_root"]


def test_body_height_scales_lengths() -> None:
    short, tall = features(body_height=1.5), features(body_height=1.8)
    for name in ("dist_rhand_root", "dist_lhand_root"):
        assert tall[name] / short[name] == pytest.approx(1.2, rel=0.02)


def test_heading_changes_no_feature() -> None:
    base = compute_features(synthesize_walk(WalkerParams(heading_deg=0.0), n_frames=200))
    for heading in (35.0, 90.0, -150.0):
        turned = compute_features(synthesize_walk(WalkerParams(heading_deg=heading), n_frames=200))
        np.testing.assert_allclose(turned, base, rtol=1e-9, atol=1e-9)
    gait = synthesize_walk(WalkerParams(heading_deg=90.0), n_frames=60)
    root = gait.joint("root")
    assert root[-1, 0] - root[0, 0] > 1.0 and abs(root[-1, 2] - root[0, 2]) < 1e-9


def test_noise_is_seeded() -> None:
    params = WalkerParams(noise_sd=0.01)
    a = synthesize_walk(params, n_frames=50, seed=1).frames
    np.testing.assert_array_equal(a, synthesize_walk(params, n_frames=50, seed=1).frames)
    b = synthesize_walk(params, n_frames=50, seed=2).frames
    assert not np.array_equal(a, b)
    clean = synthesize_walk(WalkerParams(), n_frames=50).frames
    assert np.std(a - clean) == pytest.approx(0.01, rel=0.1)


def test_the_feet_strike_once_per_cycle() -> None:
    params = WalkerParams()
    gait = synthesize_walk(params, n_frames=300, fps=30.0)
    strikes = detect_foot_strikes(gait)
    expected = gait.duration_s / params.cycle_time
    for frames in strikes.values():
        assert abs(frames.size - expected) <= 1.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("speed", 0.0),
        ("stride_length", 5.0),
        ("duty_factor", 0.3),
        ("noise_sd", -1.0),
        ("body_height", float("nan")),
        ("arm_swing_deg", True),
        ("shoulder_width", 0.5),
        ("shoulder_drop", -0.2),
        ("hip_width", 0.0),
        ("leg_length_scale", 1.5),
        ("arm_length_scale", 0.5),
    ],
)
def test_invalid_parameters_are_named(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        WalkerParams(**{field: value})


@pytest.mark.parametrize(("n_frames", "fps"), [(1, 30.0), (10, 0.0), (True, 30.0)])
def test_invalid_clip_shape_is_refused(n_frames: int, fps: float) -> None:
    with pytest.raises(ValueError, match=r"n_frames|fps"):
        synthesize_walk(n_frames=n_frames, fps=fps)


def test_random_walkers_are_varied_plausible_and_reproducible() -> None:
    first = [random_walker_params(np.random.default_rng(s)) for s in range(200)]
    again = [random_walker_params(np.random.default_rng(s)) for s in range(200)]
    assert first == again
    speeds = np.array([p.speed for p in first])
    leans = np.array([p.trunk_lean_deg for p in first])
    heads = np.array([p.head_pitch_deg for p in first])
    assert speeds.min() >= 0.6 and speeds.max() <= 2.0 and speeds.std() > 0.1
    assert all(0.85 <= p.cycle_time <= 1.6 for p in first)
    # The dominance-like latent: fast walkers are erect with the head up.
    assert np.corrcoef(speeds, leans)[0, 1] < -0.5
    assert np.corrcoef(speeds, heads)[0, 1] < -0.5
    matrix = np.array([compute_features(synthesize_walk(p, n_frames=90)) for p in first[:20]])
    assert np.isfinite(matrix).all()
    assert (matrix.std(axis=0)[: FEATURE_NAMES.index("stride_length")] > 0).all()


def test_every_feature_varies_materially_across_random_walkers() -> None:
    # A feature that barely varies among training walkers is divided by that tiny range in the
    # classifier's min-max scaling (QA item 1: the shoulder angles varied by 1e-13 degrees).
    rng = np.random.default_rng(123)
    walkers = [random_walker_params(rng) for _ in range(50)]
    matrix = compute_features_many(
        [synthesize_walk(p, n_frames=150, seed=i) for i, p in enumerate(walkers)]
    )
    relative_range = np.ptp(matrix, axis=0) / np.abs(matrix).mean(axis=0)
    too_narrow = {
        name: round(float(r), 4)
        for name, r in zip(FEATURE_NAMES, relative_range, strict=True)
        if not r >= 0.1
    }
    assert too_narrow == {}
    shoulders = matrix[:, FEATURE_NAMES.index("angle_neck_shoulders")]
    # Recorded walks in the shared data measure 129-153 degrees; the walkers cover that span.
    assert shoulders.min() < 135.0 and shoulders.max() > 155.0


def test_builds_vary_and_shoulders_follow_the_dominance_like_latent() -> None:
    walkers = [random_walker_params(np.random.default_rng(s)) for s in range(200)]
    for name, low, high in (
        ("shoulder_width", 0.21, 0.31),
        ("shoulder_drop", 0.005, 0.09),
        ("hip_width", 0.08, 0.13),
        ("leg_length_scale", 0.9, 1.1),
        ("arm_length_scale", 0.9, 1.1),
        ("body_height", 1.5, 1.95),
        ("noise_sd", 0.0002, 0.0012),
    ):
        values = np.array([getattr(p, name) for p in walkers])
        assert low <= values.min() and values.max() <= high, name
        assert values.std() > 0.1 * (high - low) / 4, name
    drops = np.array([p.shoulder_drop for p in walkers])
    leans = np.array([p.trunk_lean_deg for p in walkers])
    # Slouched walkers (low latent) also let the shoulders drop.
    assert np.corrcoef(drops, leans)[0, 1] > 0.3


@pytest.mark.parametrize(
    ("width", "drop"), [(0.258, 0.02), (0.22, 0.06), (0.3, 0.0), (0.25, -0.02)]
)
def test_shoulder_geometry_gives_the_neck_shoulder_angles(width: float, drop: float) -> None:
    f = features(shoulder_width=width, shoulder_drop=drop)
    # Hand-derived: the shoulders are w = width/2 to each side of the neck and d below it
    # along the trunk, so the triangle (left, neck, right) is isosceles.
    # A shrug (negative drop) mirrors the triangle above the neck: the same angles.
    half = math.degrees(math.atan2(abs(drop), width / 2.0))
    assert f["angle_neck_shoulders"] == pytest.approx(180.0 - 2.0 * half, abs=1e-9)
    assert f["angle_rshoulder_neck_lshoulder"] == pytest.approx(half, abs=1e-9)
    assert f["angle_lshoulder_neck_rshoulder"] == pytest.approx(half, abs=1e-9)


def test_hip_width_and_limb_lengths_set_the_segments() -> None:
    params = WalkerParams(hip_width=0.14, leg_length_scale=1.1, arm_length_scale=0.9)
    frames = synthesize_walk(params, n_frames=120).frames
    h = params.body_height
    np.testing.assert_allclose(segment_lengths(frames, "left_hip", "right_hip"), 0.14 * h)
    np.testing.assert_allclose(segment_lengths(frames, "left_hip", "left_knee"), 0.245 * 1.1 * h)
    np.testing.assert_allclose(segment_lengths(frames, "right_knee", "right_foot"), 0.246 * 1.1 * h)
    np.testing.assert_allclose(
        segment_lengths(frames, "left_shoulder", "left_elbow"), 0.186 * 0.9 * h
    )
    np.testing.assert_allclose(
        segment_lengths(frames, "right_elbow", "right_hand"), 0.146 * 0.9 * h
    )
    standard = synthesize_walk(WalkerParams(), n_frames=120).frames
    # Longer legs carry the hips higher by about the added leg length (a little more: the
    # standard legs' reach also lowers the hips of this long stride).
    rise = frames[:, J["root"], 1].mean() - standard[:, J["root"], 1].mean()
    added = 0.1 * (0.245 + 0.246) * h
    assert 0.9 * added < rise < 1.3 * added


def test_random_walker_needs_a_generator() -> None:
    with pytest.raises(ValueError, match="Generator"):
        random_walker_params(0)  # type: ignore[arg-type]
