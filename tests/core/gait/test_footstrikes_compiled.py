"""The compiled foot strikes and stride/cycle rules equal the numpy version bit for bit.

``footstrikes.stride_and_cycle_batch`` and ``foot_strikes`` run the numba kernels of
``frame_kernels``; ``stride_and_cycle_numpy`` and ``foot_strikes_numpy`` are the whole-array numpy
code they replaced. Same strikes frame for frame, the same stride and cycle values to the bit
(assert_array_equal, not allclose) and the same rule, on the real clips of ../shared/data, on
synthetic walkers, and on whatever hypothesis makes of walkers, noise, odd frame rates, short
clips and poses that are no walk at all (so that every fallback rule is reached).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from service.core.gait import (
    JOINT_INDEX,
    load_gait,
    random_walker_params,
    synthesize_walk,
)
from service.core.gait import footstrikes as fs
from service.core.gait import frame_kernels as fk
from service.core.gait.footstrikes import (
    CYCLE_METHODS,
    foot_strikes,
    foot_strikes_numpy,
    stride_and_cycle_batch,
    stride_and_cycle_numpy,
)
from tests.core.gait.test_footstrikes import half_plant_walker, walker_gait

J = JOINT_INDEX


def assert_same(frames: NDArray[np.float64], fps: float) -> None:
    """Compiled and numpy agree on the strikes and on stride, cycle and rule, bit for bit."""
    for compiled, reference in zip(
        foot_strikes(frames, fps), foot_strikes_numpy(frames, fps), strict=True
    ):
        np.testing.assert_array_equal(compiled, reference)
    for compiled_value, reference_value in zip(
        stride_and_cycle_batch(frames, fps), stride_and_cycle_numpy(frames, fps), strict=True
    ):
        np.testing.assert_array_equal(compiled_value, reference_value)


def test_every_walk_in_the_shared_data(shared_data: Path) -> None:
    paths = sorted(shared_data.rglob("*.bvh"))
    if not paths:
        pytest.fail(f"no BVH walks under {shared_data}")
    for path in paths:
        gait = load_gait(path)
        assert_same(gait.frames[None], gait.fps)
        # And the first 0.7 s, shorter than a cycle: the fallback rules.
        short = gait.frames[: max(2, round(0.7 * gait.fps))]
        assert_same(short[None], gait.fps)


def test_synthetic_batch_of_walkers() -> None:
    rng = np.random.default_rng(3)
    gaits = [synthesize_walk(random_walker_params(rng), n_frames=240, seed=i) for i in range(12)]
    frames = np.stack([g.frames for g in gaits])
    assert_same(frames, 30.0)
    # Known walkers of the rule tests: sloped floors, standing phases, starting mid-swing.
    for gait in (
        walker_gait(6.0, start=0.8),
        walker_gait(6.0, start=0.8, floor_rise_per_s=0.04),
        walker_gait(0.6),
        walker_gait(2.0, fps=24.0, cycle=1.3),
    ):
        assert_same(gait.frames[None], gait.fps)


def test_every_rule_is_reached() -> None:
    """The cases below take each of the four rules, compiled and in numpy alike."""
    walker = walker_gait(6.0, start=0.8).frames
    standing = np.repeat(walker[:1], 90, axis=0)
    short = walker_gait(0.85, start=0.3).frames
    two_frames = walker[:2]
    cases = {"strikes": walker, "foot_distance": short, "standing": standing}
    for rule, frames in cases.items():
        _, _, method = stride_and_cycle_batch(frames[None], 60.0)
        assert CYCLE_METHODS[int(method[0])] == rule
        assert_same(frames[None], 60.0)
    _, _, method = stride_and_cycle_batch(two_frames[None], 60.0)
    assert CYCLE_METHODS[int(method[0])] == "speed"
    assert_same(two_frames[None], 60.0)


def test_coincident_hips_take_the_shoulders_for_the_heading() -> None:
    # Frames where the hips coincide in plan view (and one where the shoulders do too) in a
    # clip shorter than a cycle, so that the heading of the fallback rules is used.
    frames = walker_gait(0.6).frames.copy()
    frames[3, J["right_hip"]] = frames[3, J["left_hip"]]
    frames[5, J["right_hip"]] = frames[5, J["left_hip"]]
    frames[5, J["right_shoulder"]] = frames[5, J["left_shoulder"]]
    assert_same(frames[None], 60.0)


def test_huge_coordinates_overflow_alike() -> None:
    # Coordinates whose squares overflow: the non-finite values land in the same places.
    frames = walker_gait(3.0).frames * 1e160
    with np.errstate(over="ignore", invalid="ignore"):
        assert_same(frames[None], 60.0)


@st.composite
def clips(draw: st.DrawFn) -> tuple[NDArray[np.float64], float]:
    """A batch of 1-3 equally long clips: walkers (with noise, a rising floor, a start
    mid-stride), poses at random, or a standing pose with capture noise."""
    fps = draw(st.sampled_from([12.0, 24.0, 25.0, 29.97, 30.0, 60.0, 100.0, 120.0]))
    n_frames = draw(st.integers(min_value=2, max_value=400))
    seed = draw(st.integers(min_value=0, max_value=2**32 - 1))
    rng = np.random.default_rng(seed)
    n_gaits = draw(st.integers(min_value=1, max_value=3))
    batch = np.empty((n_gaits, n_frames, 16, 3))
    for k in range(n_gaits):
        kind = draw(st.sampled_from(["walker", "synthetic", "noise", "standing"]))
        if kind == "walker":
            t = draw(st.floats(0.0, 2.0)) + np.arange(n_frames) / fps
            frames = random_walker(t, rng)
        elif kind == "synthetic":
            gait = synthesize_walk(random_walker_params(rng), n_frames=n_frames, fps=fps, seed=k)
            frames = np.array(gait.frames)
        elif kind == "noise":
            frames = rng.normal(size=(n_frames, 16, 3)) * rng.uniform(0.01, 1.0)
        else:
            frames = np.repeat(random_walker(np.zeros(1), rng), n_frames, axis=0)
        # Capture noise of up to a few millimetres, and at times a rounding to millimetres.
        frames = frames + rng.normal(size=frames.shape) * draw(st.sampled_from([0.0, 1e-4, 3e-3]))
        if draw(st.booleans()):
            frames = np.round(frames, 3)
        batch[k] = frames
    return batch, fps


def random_walker(t: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
    return half_plant_walker(
        t,
        stride=float(rng.uniform(0.4, 1.8)),
        cycle=float(rng.uniform(0.7, 1.7)),
        clearance=float(rng.uniform(0.0, 0.2)),
        floor_rise_per_s=float(rng.choice([0.0, 0.05, -0.03])),
    )


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(clips())
def test_hypothesis_clips(clip: tuple[NDArray[np.float64], float]) -> None:
    frames, fps = clip
    assert_same(frames, fps)
    # Each gait alone gives what it gives in the batch.
    stride, cycle, method = stride_and_cycle_batch(frames, fps)
    for k in range(frames.shape[0]):
        alone = stride_and_cycle_batch(frames[k : k + 1], fps)
        assert (alone[0][0], alone[1][0], alone[2][0]) == (stride[k], cycle[k], method[k])


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=700),
    st.integers(min_value=0, max_value=60),
)
def test_sliding_min_equals_numpys(values: list[float], half: int) -> None:
    fk._kernels()
    a = np.array(values)
    out = np.empty_like(a)
    fk._jit_sliding_min(a, half, out)
    np.testing.assert_array_equal(out, fs.sliding_min(a, half))


@settings(max_examples=300, deadline=None)
@given(
    # Few distinct values (ties), repeated runs and sorted rows included.
    st.lists(st.sampled_from([-2.0, -0.0, 0.0, 0.5, 1.0, 3.0]) | st.floats(-1e6, 1e6),
             min_size=1, max_size=400),
    st.floats(0.0, 1.0),
    st.sampled_from(["as is", "ascending", "descending"]),
    st.booleans(),
)
def test_order_statistic_equals_numpys_partition(
    values: list[float], where: float, order: str, with_nan: bool
) -> None:
    fk._kernels()
    a = np.array(values)
    if order != "as is":
        a = np.sort(a)[:: 1 if order == "ascending" else -1].copy()
    if with_nan:
        a[len(a) // 2] = np.nan
    # Ranks near the top (the sorted buffer) and anywhere else (np.partition).
    top_ranks = {a.size - 1, max(a.size - 1 - int(where * 31), 0)}  # 1 to 32 values above
    for rank in {round(where * (a.size - 1)), max(a.size - 33, 0), *top_ranks}:
        expected = np.partition(a, rank)[rank]
        got = fk._jit_order_statistic(a, rank)
        assert got == expected or (np.isnan(got) and np.isnan(expected)), (rank, a)


@pytest.mark.parametrize("n", [1, 7, 8, 9, 127, 128, 129, 255, 256, 300, 1000, 4099, 72_000])
def test_pairwise_sum_equals_numpys_add_reduce(n: int) -> None:
    fk._kernels()
    rng = np.random.default_rng(n)
    # Magnitudes spread over many orders, so that any other order of additions shows.
    a = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8, size=n)
    assert fk._jit_pairwise_sum(a, 0, n) == np.add.reduce(a)
    assert fk._jit_row_mean(a) == np.add.reduce(a) / n
