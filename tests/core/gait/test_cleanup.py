"""Clean-up steps on constructed poses and paths, and on the real clips that need them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.core.gait import JOINT_INDEX, load_gait
from service.core.gait.cleanup import (
    CleanupError,
    CleanupOptions,
    _longest_within,
    apply_cleanup,
    leading_calibration_frames,
    smooth_frames,
    straightest_stretch,
    tpose_mask,
)
from tests.conftest import SHARED_DATA

J = JOINT_INDEX
BVH_FILES = sorted(SHARED_DATA.rglob("*.bvh")) if SHARED_DATA.is_dir() else []
TPOSE_CLIPS = {"007_04.bvh", "007_08.bvh", "007_12.bvh"}


def _pose(arms_out: bool) -> np.ndarray:
    """A standing figure facing +z (left is +x), arms hanging or held out sideways."""
    p = np.zeros((16, 3))
    p[J["root"]] = [0, 1.0, 0]
    p[J["spine"]] = [0, 1.25, 0]
    p[J["neck"]] = [0, 1.5, 0]
    p[J["head"]] = [0, 1.65, 0]
    for side, s in (("left", 1), ("right", -1)):
        p[J[f"{side}_shoulder"]] = [0.2 * s, 1.45, 0]
        if arms_out:
            p[J[f"{side}_elbow"]] = [0.5 * s, 1.45, 0]
            p[J[f"{side}_hand"]] = [0.75 * s, 1.46, 0]
        else:
            p[J[f"{side}_elbow"]] = [0.22 * s, 1.15, 0]
            p[J[f"{side}_hand"]] = [0.23 * s, 0.9, 0.05]
        p[J[f"{side}_hip"]] = [0.1 * s, 1.0, 0]
        p[J[f"{side}_knee"]] = [0.1 * s, 0.55, 0]
        p[J[f"{side}_foot"]] = [0.1 * s, 0.1, 0]
    return p


def _walk(n: int, fps: float = 30.0, speed: float = 1.2) -> np.ndarray:
    """Hanging-arm poses translated along +z at a constant speed."""
    frames = np.repeat(_pose(False)[None], n, axis=0)
    frames[:, :, 2] += (speed / fps * np.arange(n))[:, None]
    return frames


def test_tpose_mask_on_constructed_poses() -> None:
    frames = np.stack([_pose(True), _pose(False), _pose(True)])
    np.testing.assert_array_equal(tpose_mask(frames), [True, False, True])
    one_arm = _pose(True)
    one_arm[J["right_hand"]] = [-0.23, 0.9, 0]
    assert not tpose_mask(one_arm[None])[0]


def test_a_single_tpose_frame_far_away_is_dropped() -> None:
    frames = _walk(60)
    frames[0] = _pose(True) + np.array([2.0, 0, 0])
    assert leading_calibration_frames(frames, 30.0) == 1


def test_a_held_tpose_is_dropped_but_arms_out_while_walking_are_kept() -> None:
    held = np.concatenate([np.repeat(_pose(True)[None], 10, axis=0), _walk(50)])
    assert leading_calibration_frames(held, 30.0) == 10
    walking_arms_out = _walk(50)
    walking_arms_out[:20] += _pose(True) - _pose(False)
    assert leading_calibration_frames(walking_arms_out, 30.0) == 0


def test_an_early_root_jump_drops_the_frames_before_it() -> None:
    frames = _walk(60)
    frames[:3] -= [1.5, 0, 0]  # frames 0-2 sit 1.5 m away, then the walk proper
    assert leading_calibration_frames(frames, 30.0) == 3
    late = _walk(60)
    late[:40] -= [1.5, 0, 0]  # a jump after the first half second is not calibration
    assert leading_calibration_frames(late, 30.0) == 0


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_real_clips_drop_only_the_documented_tpose_frame(path: Path) -> None:
    gait = load_gait(path, cleanup=CleanupOptions(drop_tpose=True))
    expected = 1 if path.name in TPOSE_CLIPS else 0
    assert gait.metadata["cleanup"]["dropped_leading"] == expected
    if expected:
        root = gait.frames[:, J["root"]]
        assert np.linalg.norm(np.diff(root, axis=0), axis=1).max() < 0.1  # no jump left


def _path_with_a_turn(fps: float = 30.0) -> np.ndarray:
    """3 s along +x, a 1 s half-circle turn, then 5 s along -x, all at 1.2 m/s."""
    speed = 1.2
    first = np.stack([speed * np.arange(0, 3, 1 / fps), np.zeros(int(3 * fps))], axis=1)
    radius = speed / np.pi  # half a circle in 1 s
    angle = np.arange(0, 1, 1 / fps) * np.pi
    turn = np.stack([3 * speed + radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1)
    back = np.stack(
        [3 * speed - speed * np.arange(0, 5, 1 / fps), np.full(int(5 * fps), 2 * radius)], axis=1
    )
    xz = np.concatenate([first, turn, back])
    frames = np.repeat(_pose(False)[None], len(xz), axis=0)
    frames[:, :, 0] += xz[:, :1]
    frames[:, :, 2] += xz[:, 1:]
    return frames


def test_straightest_stretch_picks_the_long_leg_of_a_turning_path() -> None:
    frames = _path_with_a_turn()
    start, stop = straightest_stretch(frames, 30.0)
    # The 5 s leg runs over frames 120-270; the 2 s heading window blurs each end by <= 1 s.
    assert 90 <= start <= 135
    assert stop == 270
    assert (stop - start) / 30.0 >= 4.0


def test_straightest_stretch_refuses_a_standing_clip() -> None:
    frames = np.repeat(_pose(False)[None], 90, axis=0)
    with pytest.raises(CleanupError, match=r"longest straight walking stretch is 0\.00 s"):
        straightest_stretch(frames, 30.0)


def test_100style_takes_trim_to_a_straight_walk(shared_data: Path) -> None:
    options = CleanupOptions(trim_straight=True)
    for name in ("Angry_FW.bvh", "Elated_FW.bvh", "Rushed_FW.bvh"):
        full = load_gait(shared_data / "100style" / name)
        gait = load_gait(shared_data / "100style" / name, cleanup=options)
        assert 1.5 <= gait.duration_s <= 0.2 * full.duration_s
        start, stop = gait.metadata["cleanup"]["kept"]
        np.testing.assert_array_equal(gait.frames, full.frames[start:stop])
        # Independent check: one-second displacements all point within the tolerance.
        root = gait.frames[:, J["root"]][:, [0, 2]]
        step = round(gait.fps)
        d = root[step:] - root[:-step]
        heading = np.degrees(np.unwrap(np.arctan2(d[:, 1], d[:, 0])))
        assert heading.max() - heading.min() < 45.0
        assert 0.5 < np.linalg.norm(d, axis=1).mean() < 2.5


def test_longest_within_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        values = np.cumsum(rng.normal(size=rng.integers(1, 40)))
        spread = float(rng.uniform(0.1, 3.0))
        best = max(
            (j - i, -i)
            for i in range(len(values))
            for j in range(i + 1, len(values) + 1)
            if np.ptp(values[i:j]) <= spread
        )
        start, stop = _longest_within(values, spread)
        assert (stop - start, -start) == best


def test_smoothing_keeps_cubics_and_damps_noise() -> None:
    t = np.arange(120) / 60.0
    cubic = np.zeros((120, 16, 3))
    cubic[..., 0] = (0.3 * t**3 - t**2 + 2 * t + 1)[:, None]
    cubic[..., 1] = (0.5 * t)[:, None]
    smoothed, window = smooth_frames(cubic, 60.0, 0.2)
    assert window == 11  # 0.2 s * 60 fps = 12 frames, made odd
    np.testing.assert_allclose(smoothed, cubic, atol=1e-9)
    noise = np.random.default_rng(0).normal(scale=0.01, size=cubic.shape)
    damped, _ = smooth_frames(cubic + noise, 60.0, 0.2)
    assert np.std(damped - cubic) < 0.6 * np.std(noise)


def test_smoothing_window_limits() -> None:
    frames = np.random.default_rng(1).normal(size=(7, 16, 3))
    assert smooth_frames(frames, 30.0, 10.0)[1] == 7  # at most the clip's length
    assert smooth_frames(frames, 30.0, 0.01)[1] == 5  # at least polyorder + 2
    short = frames[:4]
    same, window = smooth_frames(short, 30.0, 1.0)
    assert window == 1
    np.testing.assert_array_equal(same, short)


def test_apply_cleanup_order_and_report() -> None:
    frames = np.concatenate([(_pose(True) + np.array([3.0, 0, 0]))[None], _walk(120)])
    out, report = apply_cleanup(
        frames, 30.0, CleanupOptions(drop_tpose=True, trim_straight=True, smooth_window_s=0.2)
    )
    assert report["dropped_leading"] == 1
    assert report["kept"] == [1, 121]
    assert report["smooth_window_frames"] == 5  # 0.2 s * 30 fps = 6, made odd
    np.testing.assert_allclose(out, frames[1:], atol=1e-9)  # a straight line is a cubic
    untouched, report = apply_cleanup(frames, 30.0, CleanupOptions())
    assert untouched is frames or np.shares_memory(untouched, frames)
    assert report["kept"] == [0, 121] and report["dropped_leading"] == 0
    assert not CleanupOptions().any


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"smooth_window_s": 0.0}, "smooth_window_s is 0.0"),
        ({"smooth_window_s": float("nan")}, "smooth_window_s is nan"),
        ({"heading_tolerance_deg": 0}, "heading_tolerance_deg is 0"),
        ({"min_straight_s": -1}, "min_straight_s is -1"),
        ({"walking_speed_m_s": (2.0, 1.0)}, r"walking_speed_m_s is \(2.0, 1.0\)"),
    ],
)
def test_bad_options_are_refused(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(CleanupError, match=message):
        CleanupOptions(**kwargs)
