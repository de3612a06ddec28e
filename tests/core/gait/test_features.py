"""The 29 features against values derived by hand on analytic gaits (METHOD.md section 3)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from service.core.gait import (
    FEATURE_NAMES,
    FEATURE_VERSION,
    JOINT_INDEX,
    Gait,
    compute_features,
    compute_features_many,
    feature_dict,
    synthesize_walk,
)
from service.core.gait.features import features_from_frames
from service.core.gait.synth import WalkerParams

J = JOINT_INDEX
MOVING = ("rhand", "lhand", "head", "rfoot", "lfoot")


def standing_pose() -> np.ndarray:
    """A simple upright pose facing +z (left is +x), metres."""
    pose = np.zeros((16, 3))
    pose[J["root"]] = (0.0, 1.0, 0.0)
    pose[J["spine"]] = (0.0, 1.25, 0.0)
    pose[J["neck"]] = (0.0, 1.5, 0.0)
    pose[J["head"]] = (0.0, 1.7, 0.0)
    pose[J["left_shoulder"]] = (0.2, 1.5, 0.0)
    pose[J["left_elbow"]] = (0.2, 1.25, 0.0)
    pose[J["left_hand"]] = (0.2, 1.0, 0.0)
    pose[J["right_shoulder"]] = (-0.2, 1.5, 0.0)
    pose[J["right_elbow"]] = (-0.2, 1.25, 0.0)
    pose[J["right_hand"]] = (-0.2, 1.0, 0.0)
    pose[J["left_hip"]] = (0.1, 1.0, 0.0)
    pose[J["left_knee"]] = (0.1, 0.5, 0.0)
    pose[J["left_foot"]] = (0.1, 0.0, 0.0)
    pose[J["right_hip"]] = (-0.1, 1.0, 0.0)
    pose[J["right_knee"]] = (-0.1, 0.5, 0.0)
    pose[J["right_foot"]] = (-0.1, 0.0, 0.0)
    return pose


def still(pose: np.ndarray, n_frames: int = 10, fps: float = 30.0) -> Gait:
    return Gait(frames=np.repeat(pose[None], n_frames, axis=0), fps=fps)


def rotate_y(points: np.ndarray, degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    out = points.copy()
    out[..., 0] = c * points[..., 0] + s * points[..., 2]
    out[..., 2] = -s * points[..., 0] + c * points[..., 2]
    return out


def test_names_order_and_version() -> None:
    assert len(FEATURE_NAMES) == 29
    assert len(set(FEATURE_NAMES)) == 29
    assert FEATURE_NAMES[:6] == (
        "volume",
        "angle_neck_shoulders",
        "angle_rshoulder_neck_lshoulder",
        "angle_lshoulder_neck_rshoulder",
        "angle_neck_vertical_back",
        "angle_neck_head_back",
    )
    assert FEATURE_NAMES[12:17] == tuple(f"speed_{j}" for j in MOVING)
    assert FEATURE_NAMES[17:22] == tuple(f"accel_{j}" for j in MOVING)
    assert FEATURE_NAMES[22:27] == tuple(f"jerk_{j}" for j in MOVING)
    assert FEATURE_NAMES[-2:] == ("stride_length", "gait_cycle_time")
    assert FEATURE_VERSION == "1"


def test_feature_dict_matches_vector_in_order() -> None:
    gait = synthesize_walk(n_frames=90)
    d = feature_dict(gait)
    assert list(d) == list(FEATURE_NAMES)
    assert list(d.values()) == compute_features(gait).tolist()
    assert all(type(v) is float for v in d.values())


def test_t_pose_shoulder_angles() -> None:
    # Shoulders level with the neck: a straight line, 180 degrees at the neck, 0 at each shoulder.
    f = feature_dict(still(standing_pose()))
    assert f["angle_neck_shoulders"] == pytest.approx(180.0, abs=1e-9)
    assert f["angle_rshoulder_neck_lshoulder"] == pytest.approx(0.0, abs=1e-9)
    assert f["angle_lshoulder_neck_rshoulder"] == pytest.approx(0.0, abs=1e-9)


def test_right_angled_shoulder_triangle() -> None:
    # Shoulders 0.2 below and 0.2 to each side of the neck: 90 degrees at the neck, 45 at each
    # shoulder (an isosceles right triangle).
    pose = standing_pose()
    pose[J["left_shoulder"]] = (0.2, 1.3, 0.0)
    pose[J["right_shoulder"]] = (-0.2, 1.3, 0.0)
    f = feature_dict(still(pose))
    assert f["angle_neck_shoulders"] == pytest.approx(90.0, abs=1e-9)
    assert f["angle_rshoulder_neck_lshoulder"] == pytest.approx(45.0, abs=1e-9)
    assert f["angle_lshoulder_neck_rshoulder"] == pytest.approx(45.0, abs=1e-9)


def test_scalene_shoulder_triangle_angles() -> None:
    # Neck at the right angle of a 3-4-5 triangle: the angle at the left shoulder is atan(3/4)
    # (opposite 3 = |neck - right shoulder|, adjacent 4 = |neck - left shoulder|).
    pose = standing_pose()
    neck = pose[J["neck"]]
    pose[J["left_shoulder"]] = neck + np.array((0.4, 0.0, 0.0))
    pose[J["right_shoulder"]] = neck + np.array((0.0, -0.3, 0.0))
    f = feature_dict(still(pose))
    assert f["angle_neck_shoulders"] == pytest.approx(90.0, abs=1e-9)
    assert f["angle_lshoulder_neck_rshoulder"] == pytest.approx(math.degrees(math.atan(0.75)))
    assert f["angle_rshoulder_neck_lshoulder"] == pytest.approx(math.degrees(math.atan(4 / 3)))


@pytest.mark.parametrize("tilt", [0.0, 12.5, 30.0, 90.0])
def test_angle_neck_vertical_back_is_the_trunk_tilt(tilt: float) -> None:
    pose = standing_pose()
    spine = pose[J["spine"]]
    r = math.radians(tilt)
    pose[J["neck"]] = spine + 0.25 * np.array([0.0, math.cos(r), math.sin(r)])
    pose[J["head"]] = pose[J["neck"]] + 0.2 * np.array([0.0, math.cos(r), math.sin(r)])
    f = feature_dict(still(pose))
    assert f["angle_neck_vertical_back"] == pytest.approx(tilt, abs=1e-9)
    # The head continues the back, so it makes a straight angle with neck -> spine.
    assert f["angle_neck_head_back"] == pytest.approx(180.0, abs=1e-9)


@pytest.mark.parametrize("drop", [0.0, 40.0, 90.0])
def test_angle_neck_head_back_shrinks_as_the_head_drops(drop: float) -> None:
    pose = standing_pose()
    r = math.radians(drop)
    pose[J["head"]] = pose[J["neck"]] + 0.2 * np.array([0.0, math.cos(r), math.sin(r)])
    f = feature_dict(still(pose))
    assert f["angle_neck_head_back"] == pytest.approx(180.0 - drop, abs=1e-9)


def test_distances_and_areas() -> None:
    pose = standing_pose()
    root = pose[J["root"]]
    pose[J["right_foot"]] = root + np.array((0.0, -1.2, 0.5))  # 5-12-13: distance 1.3
    pose[J["left_foot"]] = root + np.array((0.6, -0.8, 0.0))  # distance 1.0
    # hands / neck: right angle at the left hand, legs 0.3 and 0.4 -> area 0.06; the right
    # hand is sqrt(0.2^2 + 0.3^2) from the root, the left hand 0.2.
    pose[J["left_hand"]] = (0.2, 1.0, 0.0)
    pose[J["right_hand"]] = (0.2, 1.0, 0.3)
    pose[J["neck"]] = (0.2, 1.4, 0.0)
    pose[J["spine"]] = (0.2, 1.2, 0.0)
    pose[J["head"]] = (0.2, 1.6, 0.0)
    f = feature_dict(still(pose))
    assert f["dist_rhand_root"] == pytest.approx(math.hypot(0.2, 0.0, 0.3))
    assert f["dist_lhand_root"] == pytest.approx(0.2)
    assert f["dist_rfoot_root"] == pytest.approx(1.3)
    assert f["dist_lfoot_root"] == pytest.approx(1.0)
    assert f["area_hands_neck"] == pytest.approx(0.06)
    # feet/root: |lf - rf| and the root's distance from that line
    lf, rf = pose[J["left_foot"]], pose[J["right_foot"]]
    expected = 0.5 * np.linalg.norm(np.cross(rf - lf, root - lf))
    assert f["area_feet_root"] == pytest.approx(float(expected))


def test_area_feet_root_simple_triangle() -> None:
    # Feet 0.2 apart on the floor, root 1 m above their midpoint: area 0.2 * 1 / 2.
    f = feature_dict(still(standing_pose()))
    assert f["area_feet_root"] == pytest.approx(0.1)
    assert f["area_hands_neck"] == pytest.approx(0.5 * 0.4 * 0.5)


def test_volume_of_the_heading_aligned_box() -> None:
    # The standing pose spans x in [-0.2, 0.2], y in [0, 1.7], z = 0; push the head forward
    # 0.3 m so the box has depth: 0.4 * 1.7 * 0.3.
    pose = standing_pose()
    pose[J["head"]] = (0.0, 1.7, 0.3)
    expected = 0.4 * 1.7 * 0.3
    assert feature_dict(still(pose))["volume"] == pytest.approx(expected)
    # Turned to face another way, the world-axis box grows but the heading-aligned one does not.
    turned = rotate_y(pose, 33.0)
    world_box = np.prod(turned.max(axis=0) - turned.min(axis=0))
    assert world_box > expected + 1e-3
    assert feature_dict(still(turned))["volume"] == pytest.approx(expected)


def test_rigid_motion_at_constant_velocity() -> None:
    # Every joint moves with the same velocity (0.9, 0, 1.2) m/s: speed 1.5, no acceleration or
    # jerk.
    fps = 50.0
    t = np.arange(40) / fps
    frames = standing_pose()[None] + t[:, None, None] * np.array([0.9, 0.0, 1.2])
    f = feature_dict(Gait(frames=frames, fps=fps))
    for joint in MOVING:
        assert f[f"speed_{joint}"] == pytest.approx(1.5, rel=1e-9)
        assert f[f"accel_{joint}"] == pytest.approx(0.0, abs=1e-8)
        assert f[f"jerk_{joint}"] == pytest.approx(0.0, abs=1e-5)


def test_constant_acceleration_and_constant_jerk() -> None:
    # p(t) = a t^2 / 2: forward differences give v[k] = a (k + 1/2) / fps, so the mean speed is
    # a (T - 1) / (2 fps); the acceleration is a exactly and the jerk 0. With p(t) = c t^3 / 6
    # the third difference is c exactly.
    fps, n = 20.0, 30
    t = np.arange(n) / fps
    a, c = 2.0, 3.0
    pose = standing_pose()[None]
    quad = pose + (0.5 * a * t**2)[:, None, None] * np.array([1.0, 0.0, 0.0])
    f = feature_dict(Gait(frames=quad, fps=fps))
    assert f["speed_head"] == pytest.approx(a * (n - 1) / (2 * fps), rel=1e-9)
    assert f["accel_head"] == pytest.approx(a, rel=1e-7)
    assert f["jerk_head"] == pytest.approx(0.0, abs=1e-4)
    cubic = pose + (c * t**3 / 6.0)[:, None, None] * np.array([0.0, 0.0, 1.0])
    f = feature_dict(Gait(frames=cubic, fps=fps))
    assert f["jerk_lfoot"] == pytest.approx(c, rel=1e-6)


def test_only_moving_joints_have_speed() -> None:
    fps = 30.0
    frames = np.repeat(standing_pose()[None], 12, axis=0)
    frames[:, J["right_hand"], 1] += np.arange(12) * 0.02  # 0.6 m/s upwards
    f = feature_dict(Gait(frames=frames, fps=fps))
    assert f["speed_rhand"] == pytest.approx(0.6)
    for joint in ("lhand", "head", "rfoot", "lfoot"):
        assert f[f"speed_{joint}"] == 0.0


@pytest.mark.parametrize("n_frames", [2, 3, 4])
def test_very_short_clips_are_finite(n_frames: int) -> None:
    gait = synthesize_walk(WalkerParams(noise_sd=0.002), n_frames=n_frames)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = feature_dict(gait)
    assert all(math.isfinite(v) for v in f.values())
    if n_frames == 2:  # no acceleration and no jerk can be observed: defined as 0.0
        assert all(f[f"accel_{j}"] == 0.0 for j in MOVING)
    if n_frames <= 3:
        assert all(f[f"jerk_{j}"] == 0.0 for j in MOVING)
    else:
        assert all(f[f"jerk_{j}"] > 0.0 for j in MOVING)
    assert f["stride_length"] > 0.0
    assert f["gait_cycle_time"] > 0.0


def test_degenerate_poses_give_finite_values_without_warnings() -> None:
    # All joints at one point: zero-length vectors everywhere, coincident hips and shoulders.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = compute_features(Gait(frames=np.zeros((5, 16, 3)), fps=30.0))
    assert np.isfinite(f).all()
    assert f[0] == 0.0  # volume
    assert f[27] == 0.0 and f[28] == 0.0  # standing still: no gait cycle


def test_heading_falls_back_to_the_shoulders_when_the_hips_coincide() -> None:
    pose = standing_pose()
    pose[J["head"]] = (0.0, 1.7, 0.3)
    pose[J["left_hip"]] = pose[J["right_hip"]] = (0.0, 1.0, 0.0)
    expected = 0.4 * 1.7 * 0.3
    assert feature_dict(still(rotate_y(pose, 71.0)))["volume"] == pytest.approx(expected)


def test_per_frame_features_are_means_over_frames() -> None:
    # Half the frames with the head dropped 60 degrees, half upright: the mean is 150.
    upright = standing_pose()
    dropped = standing_pose()
    r = math.radians(60.0)
    dropped[J["head"]] = dropped[J["neck"]] + 0.2 * np.array([0.0, math.cos(r), math.sin(r)])
    frames = np.stack([upright] * 5 + [dropped] * 5)
    assert feature_dict(Gait(frames=frames, fps=30.0))["angle_neck_head_back"] == pytest.approx(
        150.0
    )


def test_deterministic_and_batch_equals_single() -> None:
    gaits = [
        synthesize_walk(WalkerParams(noise_sd=0.003, speed=1.0 + 0.1 * i), n_frames=n, seed=i)
        for i, n in enumerate([60, 60, 61, 2, 60, 150])
    ]
    many = compute_features_many(gaits, batch_size=2)
    for i, gait in enumerate(gaits):
        np.testing.assert_array_equal(many[i], compute_features(gait))
        np.testing.assert_array_equal(compute_features(gait), compute_features(gait))
    assert many.shape == (6, 29)
    assert compute_features_many([]).shape == (0, 29)


def test_large_batches_give_the_same_numbers_as_single_gaits() -> None:
    # 10 x 300 frames is past the size where the box volume is computed joint by joint.
    gaits = [
        synthesize_walk(WalkerParams(noise_sd=0.003, heading_deg=17.0 * i), n_frames=300, seed=i)
        for i in range(10)
    ]
    many = compute_features_many(gaits, batch_size=10)
    for i, gait in enumerate(gaits):
        np.testing.assert_array_equal(many[i], compute_features(gait))


def test_features_from_frames_accepts_one_clip_or_a_batch() -> None:
    gait = synthesize_walk(n_frames=45)
    one = features_from_frames(gait.frames, gait.fps)
    batch = features_from_frames(np.stack([gait.frames, gait.frames]), gait.fps)
    assert one.shape == (29,)
    np.testing.assert_array_equal(batch[1], one)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_batch_size_is_validated(bad: object) -> None:
    with pytest.raises(ValueError, match="batch_size"):
        compute_features_many([synthesize_walk(n_frames=5)], batch_size=bad)  # type: ignore[arg-type]
