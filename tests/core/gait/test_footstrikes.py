"""Foot strikes, stride length and cycle time on walkers whose answers are known by construction."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from service.core.gait import (
    JOINT_INDEX,
    Gait,
    detect_foot_strikes,
    estimate_gait_cycle,
    load_gait,
)
from service.core.gait.footstrikes import (
    CYCLE_METHODS,
    GRAVITY,
    sliding_min,
    stride_and_cycle_batch,
)

J = JOINT_INDEX


@pytest.mark.parametrize("n_frames", [1, 2, 5, 31, 300])
@pytest.mark.parametrize("half", [0, 1, 2, 7, 16, 60, 400])
def test_sliding_min_matches_scipy(n_frames: int, half: int) -> None:
    from scipy.ndimage import minimum_filter1d

    a = np.random.default_rng(n_frames * 1000 + half).normal(size=(2, 3, n_frames))
    a[..., ::4] = a[..., :1]  # ties
    expected = minimum_filter1d(a, size=2 * half + 1, axis=-1, mode="nearest")
    np.testing.assert_array_equal(sliding_min(a, half), expected)


def half_plant_walker(
    t: np.ndarray,
    *,
    stride: float = 1.2,
    cycle: float = 1.0,
    clearance: float = 0.12,
    floor_rise_per_s: float = 0.0,
) -> np.ndarray:
    """Frames of a walker whose feet are planted for exactly half of each cycle.

    The left foot lands at x = k * stride at t = k * cycle and stays there for half a cycle, then
    swings (linearly forward, a sine arc up) to the next landing; the right foot does the same
    half a cycle later at x = (k + 1/2) * stride. The root moves at stride / cycle. The floor may
    rise steadily (a slope), which must not matter.
    """
    frames = np.zeros((t.size, 16, 3))
    speed = stride / cycle
    for foot, hip, offset, side in (
        ("left_foot", "left_hip", 0.0, 0.1),
        ("right_foot", "right_hip", 0.5, -0.1),
    ):
        phase = t / cycle - offset
        k = np.floor(phase)
        s = phase - k
        sigma = np.clip((s - 0.5) / 0.5, 0.0, 1.0)
        x = (k + offset + sigma) * stride
        frames[:, J[foot]] = np.stack(
            (np.full(t.size, side), clearance * np.sin(np.pi * sigma), x), axis=-1
        )
        frames[:, J[hip]] = np.stack((np.full(t.size, side), np.full(t.size, 0.9), speed * t), -1)
    frames[..., 1] += floor_rise_per_s * t[:, None]
    root = frames[:, J["left_hip"]] * 0.5 + frames[:, J["right_hip"]] * 0.5
    for name, (x, y) in {
        "root": (0.0, 0.0), "spine": (0.0, 0.25), "neck": (0.0, 0.5), "head": (0.0, 0.7),
        "left_shoulder": (0.2, 0.5), "left_elbow": (0.22, 0.25), "left_hand": (0.22, 0.0),
        "right_shoulder": (-0.2, 0.5), "right_elbow": (-0.22, 0.25), "right_hand": (-0.22, 0.0),
        "left_knee": (0.1, -0.45), "right_knee": (-0.1, -0.45),
    }.items():
        frames[:, J[name]] = root + np.array([x, y, 0.0])
    frames[:, J["left_knee"], 2] = frames[:, J["left_foot"], 2] * 0.5 + root[:, 2] * 0.5
    frames[:, J["right_knee"], 2] = frames[:, J["right_foot"], 2] * 0.5 + root[:, 2] * 0.5
    return frames


def walker_gait(seconds: float, fps: float = 60.0, start: float = 0.0, **kw: float) -> Gait:
    t = start + np.arange(round(seconds * fps)) / fps
    return Gait(frames=half_plant_walker(t, **kw), fps=fps)


def test_known_strikes_stride_and_cycle() -> None:
    # Starting mid-swing of the left foot (t0 = 0.8 s), 6 s at 60 fps: the left foot lands at
    # t = 1, 2, ... 6 s and the right at 1.5, 2.5, ... 6.5 s (the right foot is already planted at
    # the start, so that stance has no observed landing).
    gait = walker_gait(6.0, start=0.8)
    strikes = detect_foot_strikes(gait)
    np.testing.assert_array_equal(strikes["left"], [12, 72, 132, 192, 252, 312])
    np.testing.assert_array_equal(strikes["right"], [42, 102, 162, 222, 282, 342])
    estimate = estimate_gait_cycle(gait)
    assert estimate.method == "strikes"
    assert estimate.stride_length == pytest.approx(1.2, rel=1e-12)
    assert estimate.cycle_time == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize(("stride", "cycle"), [(0.8, 1.4), (1.6, 0.9), (1.3, 1.1)])
def test_stride_and_cycle_follow_the_construction(stride: float, cycle: float) -> None:
    gait = walker_gait(8.0, fps=120.0, start=0.3, stride=stride, cycle=cycle)
    estimate = estimate_gait_cycle(gait)
    assert estimate.method == "strikes"
    assert estimate.stride_length == pytest.approx(stride, rel=1e-9)
    # Landings fall between frames; the mean interval is exact to within a frame over the clip.
    assert estimate.cycle_time == pytest.approx(cycle, abs=1.0 / 120.0 / 4)


def test_a_rising_floor_does_not_hide_strikes() -> None:
    flat = detect_foot_strikes(walker_gait(6.0, start=0.8))
    sloped = detect_foot_strikes(walker_gait(6.0, start=0.8, floor_rise_per_s=0.04))
    np.testing.assert_array_equal(flat["left"], sloped["left"])
    np.testing.assert_array_equal(flat["right"], sloped["right"])


def test_standing_before_and_after_walking_counts_only_the_steps() -> None:
    # Walk from t = 1 s to t = 5 s: at both ends the left foot lands as the right lifts, so both
    # feet are on the ground while the subject stands still before and after.
    fps = 60.0
    walk = half_plant_walker(1.0 + np.arange(int(4 * fps) + 1) / fps)
    before = np.repeat(walk[:1], int(1.5 * fps), axis=0)
    after = np.repeat(walk[-1:], int(1.5 * fps), axis=0)
    rng = np.random.default_rng(3)
    frames = np.concatenate((before, walk, after))
    frames = frames + rng.normal(0, 0.0005, frames.shape)
    gait = Gait(frames=frames, fps=fps)
    strikes = detect_foot_strikes(gait)
    assert strikes["left"].size == 4 and strikes["right"].size == 4
    estimate = estimate_gait_cycle(gait)
    assert estimate.method == "strikes"
    assert estimate.cycle_time == pytest.approx(1.0, abs=0.02)
    assert estimate.stride_length == pytest.approx(1.2, abs=0.01)


def test_standing_still_has_no_strikes_and_no_cycle() -> None:
    rng = np.random.default_rng(0)
    frames = half_plant_walker(np.zeros(1))[0] + rng.normal(0.0, 0.001, (300, 16, 3))
    gait = Gait(frames=frames, fps=30.0)
    assert all(v.size == 0 for v in detect_foot_strikes(gait).values())
    assert estimate_gait_cycle(gait) == estimate_gait_cycle(gait)
    estimate = estimate_gait_cycle(gait)
    assert (estimate.method, estimate.stride_length, estimate.cycle_time) == ("standing", 0.0, 0.0)


def test_shorter_than_a_cycle_uses_the_foot_distance_signal() -> None:
    # From phase 0.3 to 1.15 of a 1 s cycle (0.85 s): the forward left-right foot distance is
    # -stride/2 at phase 0.5 and +stride/2 at phase 1.0, both inside the clip.
    gait = walker_gait(0.85, fps=60.0, start=0.3)
    estimate = estimate_gait_cycle(gait)
    assert estimate.method == "foot_distance"
    assert estimate.stride_length == pytest.approx(1.2, rel=1e-9)
    assert estimate.cycle_time == pytest.approx(1.0, rel=1e-9)


def test_two_frames_fall_back_to_alexanders_relation() -> None:
    gait = walker_gait(2.0 / 60.0, fps=60.0, start=0.2)
    estimate = estimate_gait_cycle(gait)
    assert estimate.method == "speed"
    frames = gait.frames
    v = np.hypot(*(frames[1, J["root"]] - frames[0, J["root"]])[[0, 2]]) * 60.0
    legs = [frames[:, J[h]] - frames[:, J[f]] for h, f in (("left_hip", "left_foot"),
                                                          ("right_hip", "right_foot"))]
    h = float(np.mean([np.linalg.norm(leg, axis=-1).mean() for leg in legs]))
    stride = 2.3 * h * (v**2 / (GRAVITY * h)) ** 0.3
    assert v == pytest.approx(1.2)
    assert estimate.stride_length == pytest.approx(stride, rel=1e-12)
    assert estimate.cycle_time == pytest.approx(stride / v, rel=1e-12)


def test_batch_reports_the_method_of_each_gait() -> None:
    clips = [walker_gait(4.0, fps=30.0, start=0.8), walker_gait(4.0, fps=30.0, start=0.1)]
    frames = np.stack([c.frames for c in clips])
    stride, cycle, method = stride_and_cycle_batch(frames, 30.0)
    assert [CYCLE_METHODS[m] for m in method] == ["strikes", "strikes"]
    assert stride == pytest.approx([1.2, 1.2])
    assert np.isfinite(cycle).all()


def test_real_strikes_are_at_least_0_4_s_apart(shared_data: Path) -> None:
    files = sorted((shared_data / "bandai_namco").rglob("*.bvh"))
    assert len(files) == 44
    counted = 0
    for file in files:
        gait = load_gait(file)
        for frames in detect_foot_strikes(gait).values():
            assert frames.dtype.kind == "i"
            gaps = np.diff(frames) / gait.fps
            assert (gaps >= 0.4).all(), f"{file.name}: strikes {frames.tolist()}"
            counted += frames.size
    assert counted > 44 * 6
    assert math.isfinite(counted)


@pytest.mark.parametrize(
    "file",
    [
        "bandai_namco/dataset-1/dataset-1_walk_normal_001.bvh",
        "bandai_namco/dataset-2/dataset-2_walk_elderly_001.bvh",
        "cmu_iclone/005_01.bvh",
        "pymo_demo/AV_8Walk_Meredith_HVHA_Rep1.bvh",
    ],
)
def test_capture_noise_barely_moves_real_strides(file: str, shared_data: Path) -> None:
    gait = load_gait(shared_data / file)
    clean = estimate_gait_cycle(gait)
    rng = np.random.default_rng(11)
    noisy = Gait(frames=gait.frames + rng.normal(0.0, 0.004, gait.frames.shape), fps=gait.fps)
    estimate = estimate_gait_cycle(noisy)
    assert clean.method == estimate.method == "strikes"
    assert estimate.stride_length == pytest.approx(clean.stride_length, rel=0.03)
    assert estimate.cycle_time == pytest.approx(clean.cycle_time, rel=0.06)
