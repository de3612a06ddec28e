"""Algorithm 1: choosing a gait of a level (seeded, uniform) and posing characters."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chisquare

from service.core.characters import (
    CandidateGait,
    GaitBank,
    NoQualifyingGaitError,
    choose_character_gait,
    choose_character_gaits,
    frame_index,
    pose_at,
    poses_at,
    walking_speed,
)
from service.core.gait.gait import GaitValidationError


def straight_walk(n_frames: int, step: tuple[float, float, float]) -> np.ndarray:
    """Every joint j at (j, j, j) + frame * step: a rigid figure moving by ``step`` per frame."""
    base = np.repeat(np.arange(16, dtype=np.float64)[:, None], 3, axis=1)
    return base[None] + np.arange(n_frames)[:, None, None] * np.asarray(step)[None, None, :]


def indexed_walk(n_frames: int) -> np.ndarray:
    """Joint j of frame k at (k * j, j, k); the root (j = 0) at (0, 0, k)."""
    k = np.arange(n_frames, dtype=np.float64)[:, None]
    j = np.arange(16, dtype=np.float64)[None, :]
    return np.stack(
        [k * j, np.broadcast_to(j, (n_frames, 16)), np.broadcast_to(k, (n_frames, 16))], axis=-1
    )


def candidate(
    gait_id: str, level: str, speed_step: float = 0.0, **features: float
) -> CandidateGait:
    return CandidateGait(
        id=gait_id,
        level5=level,
        fps=30.0,
        frames=straight_walk(11, (speed_step, 0.0, 0.0)),
        features=features,
    )


# --- walking speed -------------------------------------------------------------------------


def test_walking_speed_is_horizontal_root_distance_over_duration():
    # 0.03 m in x and 0.04 m in z per frame: 0.05 m a frame, 0.5 m over 10 frames = 1/3 s.
    frames = straight_walk(11, (0.03, 7.0, 0.04))  # vertical motion must not count
    assert walking_speed(frames, 30.0) == pytest.approx(1.5)


def test_candidate_prefers_a_given_walking_speed_feature():
    assert candidate("a", "N", 0.05, walking_speed=0.2).walking_speed == 0.2
    assert candidate("b", "N", 0.05).walking_speed == pytest.approx(1.5)


def test_candidate_validates_level_and_frames():
    with pytest.raises(ValueError, match="has level 'X'; expected one of"):
        candidate("a", "X")
    with pytest.raises(GaitValidationError, match=r"shape \(4, 15, 3\)"):
        CandidateGait(id="a", level5="N", fps=30.0, frames=np.zeros((4, 15, 3)))


# --- choosing --------------------------------------------------------------------------------


@pytest.fixture()
def pool() -> list[CandidateGait]:
    return [
        candidate("hs1", "HS", 0.01),  # 0.3 m/s
        candidate("hs2", "HS", 0.02),  # 0.6 m/s
        candidate("hs3", "HS", 0.05),  # 1.5 m/s
        candidate("d1", "D", 0.04),  # 1.2 m/s
        candidate("n1", "N", 0.03),
    ]


def test_choice_has_the_desired_level(pool):
    for seed in range(20):
        assert choose_character_gait(pool, "HS", seed=seed).level5 == "HS"
    assert choose_character_gait(pool, "D", seed=1).id == "d1"


def test_choice_is_reproducible_and_independent_of_candidate_order(pool):
    forward = [choose_character_gait(pool, "HS", seed=s).id for s in range(30)]
    backward = [choose_character_gait(pool[::-1], "HS", seed=s).id for s in range(30)]
    assert forward == backward
    # The draw is index rng.integers(3) into the id-sorted qualifying gaits.
    expected = [["hs1", "hs2", "hs3"][int(np.random.default_rng(s).integers(3))] for s in range(30)]
    assert forward == expected


def test_choice_is_uniform_among_qualifying_gaits(pool):
    rng = np.random.default_rng(123)
    counts = Counter(choose_character_gait(pool, "HS", seed=rng).id for _ in range(3000))
    assert set(counts) == {"hs1", "hs2", "hs3"}
    assert chisquare(list(counts.values())).pvalue > 0.001


def test_max_speed_keeps_only_slow_enough_gaits(pool):
    chosen = {choose_character_gait(pool, "HS", max_speed=0.6, seed=s).id for s in range(40)}
    assert chosen == {"hs1", "hs2"}  # 0.6 m/s itself qualifies: "at most v"


def test_requirement_and_max_speed_combine(pool):
    chosen = {
        choose_character_gait(
            pool, "HS", max_speed=1.0, requirement=lambda g: g.id != "hs1", seed=s
        ).id
        for s in range(20)
    }
    assert chosen == {"hs2"}


def test_no_gait_of_the_level_is_explained(pool):
    with pytest.raises(
        NoQualifyingGaitError,
        match=r"no gait is labelled HD \(5 labelled gaits; levels present: HS, N, D\)",
    ):
        choose_character_gait(pool, "HD")


def test_no_gait_meeting_the_requirement_is_explained(pool):
    with pytest.raises(
        NoQualifyingGaitError,
        match=r"none of the 3 gaits labelled HS meets walking speed <= 0.1 m/s "
        r"\(the slowest walks at 0.30 m/s\)",
    ):
        choose_character_gait(pool, "HS", max_speed=0.1)
    with pytest.raises(NoQualifyingGaitError, match="meets the given requirement"):
        choose_character_gait(pool, "HS", requirement=lambda g: False)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"level": "XX"}, "level is 'XX'; expected one of"),
        ({"level": "HS", "max_speed": -1.0}, "max_speed is -1.0"),
        ({"level": "HS", "max_speed": float("nan")}, "max_speed is nan"),
        ({"level": "HS", "max_speed": True}, "max_speed is True"),
    ],
)
def test_bad_arguments_are_named(pool, kwargs, message):
    with pytest.raises(ValueError, match=message):
        choose_character_gait(pool, **kwargs)


# --- posing ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("t", "fps", "n_frames", "expected"),
    [
        (0.0, 30.0, 25, 0),
        (0.1, 30.0, 25, 3),  # 0.1 * 30 = 3.0000000000000004 -> 3
        (1.0, 30.0, 25, 5),  # frame 30 wraps to 30 - 25
        (0.0999, 10.0, 4, 0),
        (2.5, 2.0, 4, 1),  # floor(5) mod 4
        (-0.01, 100.0, 10, 9),  # floor(-1) mod 10
    ],
)
def test_frame_index_is_floor_t_fps_mod_t(t, fps, n_frames, expected):
    assert frame_index(t, fps, n_frames) == expected


def test_pose_is_the_frame_relative_to_its_root_placed_at_the_root_position():
    frames = indexed_walk(8)
    pose = pose_at(frames, 2.0, 2.5, (10.0, 1.0, 5.0))  # frame floor(5) mod 8 = 5
    j = np.arange(16, dtype=np.float64)
    np.testing.assert_array_equal(pose[:, 0], 10.0 + 5 * j)
    np.testing.assert_array_equal(pose[:, 1], 1.0 + j)
    np.testing.assert_array_equal(pose[:, 2], np.full(16, 5.0))
    np.testing.assert_array_equal(pose[0], [10.0, 1.0, 5.0])


def test_heading_turns_the_pose_about_the_vertical_through_the_root():
    frames = indexed_walk(3)
    pose = pose_at(frames, 1.0, 1.0, (0.0, 0.0, 0.0), heading=np.pi / 2)  # frame 1
    # Frame 1 joint j is (j, j, 0) relative to the root; +90 degrees about +y maps x to -z.
    j = np.arange(16, dtype=np.float64)
    np.testing.assert_allclose(pose, np.stack([np.zeros(16), j, -j], axis=1), atol=1e-12)


def test_pose_at_refuses_bad_input():
    with pytest.raises(ValueError, match=r"root_position has shape \(2,\); expected \(3,\)"):
        pose_at(indexed_walk(3), 30.0, 0.0, (0.0, 0.0))
    with pytest.raises(ValueError, match="non-finite time"):
        pose_at(indexed_walk(3), 30.0, float("inf"))
    with pytest.raises(GaitValidationError, match="fps"):
        pose_at(indexed_walk(3), 0.0, 0.0)


def test_poses_at_equals_pose_at_for_each_character():
    rng = np.random.default_rng(5)
    gaits = [(rng.normal(size=(40, 16, 3)), 30.0), (rng.normal(size=(17, 16, 3)), 120.0)]
    bank = GaitBank.from_gaits(gaits)
    n = 50
    index = rng.integers(2, size=n)
    roots = rng.normal(size=(n, 3))
    starts = rng.uniform(0, 3, size=n)
    headings = rng.uniform(-np.pi, np.pi, size=n)
    t = 7.3
    poses = poses_at(bank, index, t, roots, start_times=starts, headings=headings)
    assert poses.shape == (n, 16, 3)
    for i in range(n):
        frames, fps = gaits[index[i]]
        expected = pose_at(frames, fps, t - starts[i], roots[i], heading=headings[i])
        np.testing.assert_allclose(poses[i], expected, rtol=0, atol=1e-12)
    plain = poses_at(bank, index, t, roots)
    for i in range(n):
        frames, fps = gaits[index[i]]
        np.testing.assert_array_equal(plain[i], pose_at(frames, fps, t, roots[i]))


def test_poses_at_accepts_a_clock_per_character():
    bank = GaitBank.from_gaits([(indexed_walk(4), 1.0)])
    poses = poses_at(bank, np.array([0, 0, 0]), np.array([0.0, 1.0, 6.0]), np.zeros((3, 3)))
    # Frames 0, 1 and 6 mod 4 = 2; joint 1's x is k * 1 relative to the root.
    np.testing.assert_array_equal(poses[:, 1, 0], [0.0, 1.0, 2.0])


def test_poses_at_refuses_bad_input():
    bank = GaitBank.from_gaits([(indexed_walk(4), 1.0)])
    with pytest.raises(ValueError, match=r"gait_index ranges over 0..1; expected 0..0"):
        poses_at(bank, np.array([0, 1]), 0.0, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="expected \\(N,\\) integers"):
        poses_at(bank, np.array([0.5]), 0.0, np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"root_positions has shape \(1, 3\); expected \(2, 3\)"):
        poses_at(bank, np.array([0, 0]), 0.0, np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"non-finite value \(nan\) at index \(1, 2\)"):
        poses_at(bank, np.array([0, 0]), 0.0, np.array([[0.0, 0, 0], [0, 0, np.nan]]))
    with pytest.raises(ValueError, match="no gaits given"):
        GaitBank.from_gaits([])


# --- real motion capture -----------------------------------------------------------------------


def test_walking_speed_orders_real_cmu_walks_and_max_speed_uses_it(shared_data):
    from service.core.gait.cleanup import CleanupOptions
    from service.core.gait.loading import load_gait

    # CMU subject 7: 07_04 "slow walk", 07_01 "walk", 07_12 "brisk walk" (iClone retargets;
    # frame 0 of 07_04 and 07_12 is a T-pose away from the walk, hence drop_tpose).
    speeds = {}
    candidates = []
    for name in ("007_04", "007_01", "007_12"):
        gait = load_gait(
            shared_data / "cmu_iclone" / f"{name}.bvh", cleanup=CleanupOptions(drop_tpose=True)
        )
        candidates.append(CandidateGait(id=name, level5="N", fps=gait.fps, frames=gait.frames))
        speeds[name] = candidates[-1].walking_speed
    assert speeds["007_04"] < speeds["007_01"] < speeds["007_12"]
    assert speeds["007_04"] > 0.5 and speeds["007_12"] < 3.0  # human walking speeds, m/s
    limit = (speeds["007_04"] + speeds["007_01"]) / 2
    assert {
        choose_character_gait(candidates, "N", max_speed=limit, seed=s).id for s in range(10)
    } == {"007_04"}
    pose = pose_at(candidates[1].frames, candidates[1].fps, 0.5, (1.0, 0.9, 2.0))
    np.testing.assert_array_equal(pose[0], [1.0, 0.9, 2.0])
    assert pose[3, 1] > pose[0, 1] > pose[12, 1]  # head above the pelvis above the left foot


# --- properties ------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    t=st.floats(min_value=-1e4, max_value=1e4, allow_nan=False),
    fps=st.floats(min_value=1.0, max_value=1000.0),
    n_frames=st.integers(min_value=2, max_value=5000),
)
def test_frame_index_matches_the_formula_in_plain_python(t, fps, n_frames):
    assert frame_index(t, fps, n_frames) == math.floor(t * fps) % n_frames


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), t=st.floats(0, 100))
def test_poses_put_the_root_on_its_position_and_turn_rigidly(seed, n, t):
    rng = np.random.default_rng(seed)
    gaits = [(rng.normal(size=(int(rng.integers(2, 30)), 16, 3)), 30.0) for _ in range(3)]
    bank = GaitBank.from_gaits(gaits)
    index = rng.integers(3, size=n)
    roots = rng.normal(scale=10, size=(n, 3))
    headings = rng.uniform(-np.pi, np.pi, size=n)
    straight = poses_at(bank, index, t, roots)
    turned = poses_at(bank, index, t, roots, headings=headings)
    np.testing.assert_array_equal(straight[:, 0], roots)
    np.testing.assert_allclose(turned[:, 0], roots, atol=1e-12)
    # A turn about the vertical keeps heights and each joint's distance from the root.
    np.testing.assert_allclose(turned[:, :, 1], straight[:, :, 1], atol=1e-12)
    np.testing.assert_allclose(
        np.linalg.norm(turned - roots[:, None], axis=2),
        np.linalg.norm(straight - roots[:, None], axis=2),
        atol=1e-9,
    )


# --- many characters at once -------------------------------------------------------------------


def test_batch_choice_gives_each_character_a_qualifying_gait_of_its_level(pool):
    levels = ["HS", "D", "HS", "N"] * 250
    chosen = choose_character_gaits(pool, levels, max_speed=1.3, seed=9)
    assert [c.level5 for c in chosen] == levels
    assert all(c.walking_speed <= 1.3 for c in chosen)
    assert chosen == choose_character_gaits(pool[::-1], levels, max_speed=1.3, seed=9)
    hs = Counter(c.id for c, level in zip(chosen, levels, strict=True) if level == "HS")
    assert set(hs) == {"hs1", "hs2"}  # hs3 walks at 1.5 m/s
    assert chisquare(list(hs.values())).pvalue > 0.001


def test_batch_choice_fails_like_a_single_choice(pool):
    assert choose_character_gaits(pool, []) == []
    with pytest.raises(NoQualifyingGaitError, match="no gait is labelled HD"):
        choose_character_gaits(pool, ["HS", "HD"], seed=0)
    with pytest.raises(ValueError, match="max_speed is -2"):
        choose_character_gaits(pool, ["HS"], max_speed=-2)
