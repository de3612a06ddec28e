"""The optimised features pinned to a slow, straightforward restatement of the same definitions.

``reference_features`` below follows METHOD.md section 3 and the documented foot-strike rule of
``stride_and_cycle_batch`` one gait, one frame and one foot at a time, with np.cross,
np.linalg.norm, sorted() and plain loops: nothing shared with the vectorised and compiled product
code but the thresholds. Its values were checked against the implementation this optimisation
replaced (commit 4746ef3) on the same gaits. The optimised code must agree to 1e-12 (relative and
absolute; only the order of a few floating-point operations may differ), must find the same foot
strikes frame for frame, and must choose the same stride/cycle rule.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from service.core.gait import (
    JOINT_INDEX,
    Gait,
    compute_features,
    compute_features_many,
    detect_foot_strikes,
    estimate_gait_cycle,
    load_gait,
    random_walker_params,
    synthesize_walk,
)
from service.core.gait import footstrikes as fs
from tests.core.gait.test_footstrikes import walker_gait

J = JOINT_INDEX
UP = np.array([0.0, 1.0, 0.0])
MOVING = ("right_hand", "left_hand", "head", "right_foot", "left_foot")
TOL = {"rtol": 1e-12, "atol": 1e-12}


def angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in radians, atan2(|a x b|, a . b)."""
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b)))


def heading(pose: np.ndarray) -> np.ndarray:
    """Unit horizontal forward direction: (left_hip - right_hip) x up, shoulders, then +z."""
    for left, right in (("left_hip", "right_hip"), ("left_shoulder", "right_shoulder")):
        forward = np.cross(pose[J[left]] - pose[J[right]], UP)
        forward[1] = 0.0
        length = float(np.linalg.norm(forward))
        if length > 1e-9:
            return forward / length
    return np.array([0.0, 0.0, 1.0])


def per_frame(pose: np.ndarray) -> list[float]:
    """Features 1-12 of one pose (16 x 3)."""
    forward = heading(pose)
    side = np.cross(forward, UP)
    extents = [float(np.ptp(pose @ axis)) for axis in (forward, UP, side)]
    p = {name: pose[J[name]] for name in J}
    neck = p["neck"]
    back = neck - p["spine"]
    return [
        extents[0] * extents[1] * extents[2],
        angle(p["left_shoulder"] - neck, p["right_shoulder"] - neck),
        angle(neck - p["right_shoulder"], p["left_shoulder"] - p["right_shoulder"]),
        angle(neck - p["left_shoulder"], p["right_shoulder"] - p["left_shoulder"]),
        angle(back, UP),
        angle(p["head"] - neck, p["spine"] - neck),
        *(
            float(np.linalg.norm(p[j] - p["root"]))
            for j in ("right_hand", "left_hand", "right_foot", "left_foot")
        ),
        0.5
        * float(np.linalg.norm(np.cross(p["right_hand"] - p["left_hand"], neck - p["left_hand"]))),
        0.5
        * float(
            np.linalg.norm(np.cross(p["right_foot"] - p["left_foot"], p["root"] - p["left_foot"]))
        ),
    ]


def leg_length(frames: np.ndarray, step: int = 1) -> float:
    """Mean hip-foot distance over every step-th frame, averaged over the two legs."""
    legs = [
        float(np.mean(np.linalg.norm(frames[::step, J[hip]] - frames[::step, J[foot]], axis=1)))
        for hip, foot in (("left_hip", "left_foot"), ("right_hip", "right_foot"))
    ]
    return (legs[0] + legs[1]) / 2.0


def window_min(a: np.ndarray, t: int, half: int) -> float:
    return float(a[max(0, t - half) : t + half + 1].min())


def strikes_of_foot(foot: np.ndarray, fps: float, scale: float) -> list[tuple[int, int]]:
    """(landing frame, lowest frame) of each strike of one foot trajectory (T x 3)."""
    n = len(foot)
    height = foot[:, 1]
    step_speed = [float(np.linalg.norm(foot[t + 1] - foot[t])) * fps for t in range(n - 1)]
    speed = [
        step_speed[0]
        if t == 0
        else step_speed[-1]
        if t == n - 1
        else min(step_speed[t - 1], step_speed[t])
        for t in range(n)
    ]
    mean_speed = sum(step_speed) / len(step_speed)
    ground = min(max(1, math.ceil(fs.GROUND_WINDOW_S * fps)), n)
    lift = [float(height[t]) - window_min(height, t, ground) for t in range(n)]
    span = max(sorted(lift)[math.ceil(0.95 * (n - 1))], fs.MIN_LIFT * scale)
    near = [v <= fs.GROUND_BAND * span for v in lift]
    swinging = [
        lift[t] > fs.LIFT_BAND * span or (speed[t] > mean_speed and not near[t]) for t in range(n)
    ]
    settled = [near[t] and speed[t] <= fs.SLOW_FRACTION * mean_speed for t in range(n)]
    local = min(max(1, math.ceil(fs.LOCAL_MIN_S * fps)), n)
    reach = max(1, math.ceil(fs.SETTLE_S * fps))
    speeds = np.array(speed)
    candidates = [
        t
        for t in range(n)
        if height[t] <= window_min(height, t, local)
        and near[t]
        and window_min(speeds, t, reach) <= fs.SLOW_FRACTION * mean_speed
    ]
    valid, previous = [], -1
    for t in candidates:
        if any(swinging[previous + 1 : t + 1]):
            valid.append(t)
        previous = t
    found = []
    for t in valid:
        start = t
        if settled[t]:
            while start > 0 and settled[start - 1]:
                start -= 1
        found.append((start, t))
    # A landing too soon after the previous valid one is a second dip of the same stance.
    return [
        s
        for i, s in enumerate(found)
        if i == 0 or s[0] - found[i - 1][0] >= fs.MIN_SEPARATION_S * fps
    ]


def reference_cycle(frames: np.ndarray, fps: float) -> tuple[float, float, str]:
    """Stride length, cycle time and rule, as ``stride_and_cycle_batch`` documents them."""
    scale = leg_length(frames, 4)
    dists, times = [], []
    for name in ("left_foot", "right_foot"):
        foot = frames[:, J[name]]
        strikes = strikes_of_foot(foot, fps, scale)
        for (k0, m0), (k1, m1) in itertools.pairwise(strikes):
            dists.append(math.hypot(foot[m1, 0] - foot[m0, 0], foot[m1, 2] - foot[m0, 2]))
            times.append((k1 - k0) / fps)
    if dists:
        return sum(dists) / len(dists), sum(times) / len(times), "strikes"
    n = len(frames)
    h = leg_length(frames)
    d = np.array(
        [
            float(
                np.dot(frames[t, J["left_foot"]] - frames[t, J["right_foot"]], heading(frames[t]))
            )
            for t in range(n)
        ]
    )
    tol = fs.TIE_TOLERANCE * h
    centres, interior = [], True
    for near in (d >= d.max() - tol, d <= d.min() + tol):
        idx = np.flatnonzero(near)
        interior = interior and idx[0] > 0 and idx[-1] < n - 1
        centres.append((idx[0] + idx[-1]) / 2.0)
    if interior and d.max() - d.min() >= fs.MIN_ALTERNATION * h:
        return float(d.max() - d.min()), 2.0 * abs(centres[0] - centres[1]) / fps, "foot_distance"
    root = frames[:, J["root"]]
    v = float(np.mean(np.hypot(np.diff(root[:, 0]), np.diff(root[:, 2])))) * fps
    if v < fs.STANDING_SPEED:
        return 0.0, 0.0, "standing"
    stride = 2.3 * h * (v**2 / (fs.GRAVITY * h)) ** 0.3
    return stride, stride / v, "speed"


def reference_features(gait: Gait) -> np.ndarray:
    frames, fps = gait.frames, gait.fps
    posture = np.mean([per_frame(pose) for pose in frames], axis=0)
    posture[1:6] = np.degrees(posture[1:6])
    movement = []
    for order in (1, 2, 3):
        for name in MOVING:
            diffs = np.diff(frames[:, J[name]], n=order, axis=0) * fps**order
            movement.append(float(np.mean(np.linalg.norm(diffs, axis=1))) if len(diffs) else 0.0)
    stride, cycle, _ = reference_cycle(frames, fps)
    return np.array([*posture, *movement, stride, cycle])


def _synthetic() -> list[Gait]:
    rng = np.random.default_rng(20261212)
    gaits = []
    for i, (n_frames, fps, noise) in enumerate(
        [
            (300, 30.0, 0.003),
            (300, 30.0, 0.0),
            (300, 30.0, 0.01),
            (301, 60.0, 0.003),
            (240, 120.0, 0.002),
            (61, 30.0, 0.003),
            (20, 30.0, 0.0),
            (5, 24.0, 0.003),
            (4, 30.0, 0.0),
            (3, 30.0, 0.003),
            (2, 60.0, 0.0),
        ]
    ):
        params = dataclasses.replace(random_walker_params(rng), noise_sd=noise)
        gaits.append(synthesize_walk(params, n_frames=n_frames, fps=fps, seed=i))
    standing = np.repeat(gaits[0].frames[:1], 90, axis=0)
    gaits.append(Gait(frames=standing, fps=30.0))
    # Hips coinciding in plan view for a stretch: the heading falls back to the shoulders.
    hips = gaits[0].frames.copy()
    hips[100:150, J["right_hip"], 0::2] = hips[100:150, J["left_hip"], 0::2]
    gaits.append(Gait(frames=hips, fps=30.0))
    gaits.append(walker_gait(6.0, start=0.8))
    gaits.append(walker_gait(6.0, start=0.8, floor_rise_per_s=0.04))
    return gaits


SYNTHETIC = _synthetic()
# Real clips of each skeleton family, from the short to the long and turning takes.
REAL_FILES = [
    "bandai_namco/dataset-1/dataset-1_walk_normal_002.bvh",
    "bandai_namco/dataset-1/dataset-1_walk_normal_001.bvh",
    "cmu_bvh11/131_01.bvh",
    "cmu_iclone/002_01.bvh",
    "100style/Rushed_FW.bvh",
    "pymo_demo/AV_8Walk_Meredith_HVHA_Rep1.bvh",
]


def _real(shared_data: Path) -> list[Gait]:
    paths = [shared_data / name for name in REAL_FILES]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        pytest.fail(f"expected clips missing from the shared data: {missing}")
    return [load_gait(p) for p in paths]


@pytest.mark.parametrize("index", range(len(SYNTHETIC)))
def test_synthetic_gaits_match_the_reference(index: int) -> None:
    gait = SYNTHETIC[index]
    np.testing.assert_allclose(compute_features(gait), reference_features(gait), **TOL)


def test_real_gaits_match_the_reference(shared_data: Path) -> None:
    for gait in _real(shared_data):
        np.testing.assert_allclose(
            compute_features(gait), reference_features(gait), err_msg=gait.source, **TOL
        )


def test_foot_strikes_and_rules_match_the_reference(shared_data: Path) -> None:
    for gait in [*SYNTHETIC, *_real(shared_data)]:
        scale = leg_length(gait.frames, 4)
        strikes = detect_foot_strikes(gait)
        for side in ("left", "right"):
            expected = [
                k for k, _ in strikes_of_foot(gait.frames[:, J[f"{side}_foot"]], gait.fps, scale)
            ]
            assert strikes[side].tolist() == expected, (gait.source, side)
        assert estimate_gait_cycle(gait).method == reference_cycle(gait.frames, gait.fps)[2]


def test_batched_equals_one_by_one_bit_for_bit(shared_data: Path) -> None:
    # Mixed lengths and frame rates, several gaits per batch, and a batch size that splits them.
    gaits = [*SYNTHETIC, *SYNTHETIC[:3], *_real(shared_data)]
    one_by_one = np.array([compute_features(g) for g in gaits])
    np.testing.assert_array_equal(compute_features_many(gaits), one_by_one)
    np.testing.assert_array_equal(compute_features_many(gaits, batch_size=2), one_by_one)
