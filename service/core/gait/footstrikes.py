"""Foot strikes, stride length and gait-cycle time (features 28 and 29 of METHOD.md section 3).

Everything here works on a batch of equally long clips, ``frames`` of shape (N, T, 16, 3).
The rules are documented in ``stride_and_cycle_batch`` and computed twice:

* compiled (``frame_kernels.stride_and_cycle``, numba): one pass per foot in time, what the
  public functions and the features use. A single gait costs a few microseconds, where the
  numpy version pays some sixty whole-array calls;
* in whole-array numpy (``stride_and_cycle_numpy``, ``foot_strikes_numpy``): the reference
  the compiled version is tested against, bit for bit (same strikes, same stride and cycle
  values, same rule).

One deliberate difference: numpy computes the heading of the fallback rules over every gait of
the batch at once, so one gait whose hips coincide in plan view in some frame changes how the
others' headings are normalised (hypot instead of a square root, a last-bit difference); the
compiled version decides this per gait, so that a gait's values never depend on its batch.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from service.core.gait import frame_kernels
from service.core.gait.gait import JOINT_INDEX, Gait

__all__ = [
    "CYCLE_METHODS",
    "GaitCycleEstimate",
    "detect_foot_strikes",
    "estimate_gait_cycle",
    "fill_components",
    "finish_speed_rule",
    "foot_strikes",
    "foot_strikes_numpy",
    "heading_xz",
    "rule_parameters",
    "sliding_min",
    "stride_and_cycle_batch",
    "stride_and_cycle_components",
    "stride_and_cycle_numpy",
    "to_components",
]

_FEET: Final = (JOINT_INDEX["left_foot"], JOINT_INDEX["right_foot"])
_HIPS: Final = (JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"])


def _pair(first: int, second: int) -> slice | list[int]:
    """Selects joints (first, second): a slice (so a view, not a copy) when first < second."""
    return slice(first, second + 1, second - first) if first < second else [first, second]


# q[_FEET_PAIR] is (left foot, right foot), q[_HIPS_PAIR] (left hip, right hip).
_FEET_PAIR: Final = _pair(*_FEET)
_HIPS_PAIR: Final = _pair(*_HIPS)
_ROOT: Final = JOINT_INDEX["root"]

# A strike candidate is the lowest point of that foot within +-LOCAL_MIN_S (shorter than any
# swing, so neighbouring stances do not compete even at a brisk 0.8 s cycle), and strikes of the
# same foot are at least MIN_SEPARATION_S apart (a human gait cycle is 0.8-1.6 s).
LOCAL_MIN_S: Final = 0.25
MIN_SEPARATION_S: Final = 0.4
# Height band, as fractions of the foot's typical height above the local ground (the 95th
# percentile of height minus the lowest height within +-GROUND_WINDOW_S): a strike lies in the
# lowest quarter; the foot counts as swinging in the upper half.
GROUND_WINDOW_S: Final = 0.5
GROUND_BAND: Final = 0.25
LIFT_BAND: Final = 0.5
# A strike's foot speed is below this fraction of the foot's mean speed over the clip (a foot's
# mean speed is the walking speed: it is still in stance and about twice as fast in swing).
SLOW_FRACTION: Final = 0.5
# ...reached within +-SETTLE_S of the candidate (the ankle may still move at its lowest point).
SETTLE_S: Final = 0.1
# The smallest typical lift of a stepping foot, in leg lengths (an ankle rises ~0.1-0.2 leg
# lengths in swing; 1-mm capture noise while standing stays far below this).
MIN_LIFT: Final = 0.04
# The foot-distance fallback needs the feet to alternate by at least this share of leg length.
MIN_ALTERNATION: Final = 0.2
# Values of the foot-distance signal within this many leg lengths of its extremum tie with it.
TIE_TOLERANCE: Final = 1e-3
# Below this root speed (m/s) a clip is treated as standing: stride 0 m, cycle 0 s.
STANDING_SPEED: Final = 0.05
GRAVITY: Final = 9.81
# The leg length that scales the strike thresholds is averaged over every 4th frame.
_SCALE_STEP: Final = 4

CYCLE_METHODS: Final = ("strikes", "foot_distance", "speed", "standing")


@dataclass(frozen=True)
class GaitCycleEstimate:
    """Stride length (m), cycle time (s) and how they were obtained (one of CYCLE_METHODS)."""

    stride_length: float
    cycle_time: float
    method: str


def to_components(frames: NDArray[np.float64]) -> NDArray[np.float64]:
    """Frames (N, T, 16, 3) rearranged joint- and component-major, (16, 3, N, T), C-contiguous.

    In this layout every joint coordinate is one contiguous (N, T) block, so per-frame vector
    arithmetic and reductions over joints are plain element-wise passes (several times faster
    than working on the interleaved xyz triples).
    """
    n_gaits, n_frames = frames.shape[:2]
    q = np.empty((frames.shape[2], frames.shape[3], n_gaits, n_frames))
    for k in range(n_gaits):
        fill_components(q, k, frames[k])
    return q


# Frames are rearranged this many at a time: the block being read (256 x 48 values) stays in the
# CPU cache while its 48 coordinate rows are gathered, about twice as fast on long clips as one
# strided copy of the whole clip.
_COPY_BLOCK: Final = 256


def fill_components(q: NDArray[np.float64], k: int, frames: NDArray[np.float64]) -> None:
    """Write one gait's frames (T, 16, 3) into ``q[:, :, k, :]`` of the (16, 3, N, T) layout."""
    target = q[:, :, k]
    n_frames = frames.shape[0]
    if n_frames <= _COPY_BLOCK:
        target[...] = frames.transpose(1, 2, 0)
        return
    for start in range(0, n_frames, _COPY_BLOCK):
        stop = start + _COPY_BLOCK
        target[:, :, start:stop] = frames[start:stop].transpose(1, 2, 0)


def heading_xz(q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit horizontal forward direction per frame, as its x and z components.

    Parameters
    ----------
    q : ndarray, shape (16, 3, N, T)
        Frames in the component-major layout of ``to_components``.

    Returns
    -------
    fx, fz : ndarray, shape (N, T)

    Notes
    -----
    METHOD.md section 3, feature 1: forward = (left_hip - right_hip) x up, made horizontal and unit
    length; with up = (0, 1, 0) and d = left_hip - right_hip this is (-d_z, 0, d_x) / |(d_x, d_z)|.
    Where the hips coincide in plan view the shoulders stand in, and where those coincide too the
    forward direction is +z, so the result is always a unit vector and never NaN.
    """
    dx = q[_HIPS[0], 0] - q[_HIPS[1], 0]
    dz = q[_HIPS[0], 2] - q[_HIPS[1], 2]
    # sqrt of the sum of squares, not np.hypot: several times faster, and |d| is far from
    # overflow or underflow for positions in metres.
    norm = np.sqrt(dx * dx + dz * dz)
    bad = norm <= 1e-9
    if bad.any():
        ls, rs = JOINT_INDEX["left_shoulder"], JOINT_INDEX["right_shoulder"]
        dx = np.where(bad, q[ls, 0] - q[rs, 0], dx)
        dz = np.where(bad, q[ls, 2] - q[rs, 2], dz)
        norm = np.hypot(dx, dz)
        still_bad = norm <= 1e-9
        dx = np.where(still_bad, 1.0, dx)
        dz = np.where(still_bad, 0.0, dz)
        norm = np.where(still_bad, 1.0, norm)
    return -dz / norm, dx / norm


def sliding_min(a: NDArray[np.float64], half: int) -> NDArray[np.float64]:
    """Minimum of ``a`` over the window [t - half, t + half] along the last axis, clipped at the
    ends (what ``scipy.ndimage.minimum_filter1d(a, 2 * half + 1, mode="nearest")`` gives).

    Notes
    -----
    A sparse table: with the ends padded by +inf, m_1 = a and m_2s[i] = min(m_s[i], m_s[i + s])
    is the minimum of a window of 2s samples; the window of w = 2 half + 1 samples is covered
    by two overlapping windows of the largest power of two s <= w,
    min(m_s[t], m_s[t + w - s]). That is ceil(log2 w) + 1 whole-array ``np.minimum`` passes,
    several times faster than a filter call per row on short rows.
    """
    return _sliding_mins(a, (half,))[0]


def _sliding_mins(a: NDArray[np.float64], halves: tuple[int, ...]) -> list[NDArray[np.float64]]:
    """``sliding_min(a, h)`` for each h in ``halves``, sharing one sparse table.

    The ends are padded by P = max(halves) samples of +inf; the window [t - h, t + h] of
    ``a`` is then [t + P - h, t + P + h] of the padded row, covered by the two windows of the
    largest power of two s <= 2 h + 1 that start at t + P - h and t + P + h + 1 - s.
    """
    pad_len = max(halves)
    if pad_len < 1:
        return [a.copy() for _ in halves]
    pad = np.full((*a.shape[:-1], pad_len), np.inf)
    m = np.concatenate((pad, a, pad), axis=-1)
    levels = {1: m}
    span = 1
    while 2 * span <= 2 * pad_len + 1:
        m = np.minimum(m[..., :-span], m[..., span:])
        span *= 2
        levels[span] = m
    n = a.shape[-1]
    out = []
    for half in halves:
        if half < 1:
            out.append(a.copy())
            continue
        width = 2 * half + 1
        span = 1
        while 2 * span <= width:
            span *= 2
        level = levels[span]
        first = pad_len - half
        second = first + width - span
        out.append(np.minimum(level[..., first : first + n], level[..., second : second + n]))
    return out


def _leg_length(q: NDArray[np.float64], step: int = 1) -> NDArray[np.float64]:
    """Mean hip-to-foot distance of each gait of a batch in the ``to_components`` layout, (N,).

    ``step`` > 1 averages every step-th frame only: enough for a size scale (the strike
    thresholds), and cheaper.
    """
    leg = q[_HIPS_PAIR, :, :, ::step] - q[_FEET_PAIR, :, :, ::step]
    length = np.einsum("fc...,fc...->f...", leg, leg)
    per_leg = np.add.reduce(np.sqrt(length, out=length), axis=-1) / length.shape[-1]
    return np.asarray((per_leg[0] + per_leg[1]) / 2.0)


def _step_speed(feet: NDArray[np.float64], fps: float) -> NDArray[np.float64]:
    """|p[t+1] - p[t]| fps of each foot, shape (2, N, T - 1), from ``feet`` (2, 3, N, T)."""
    steps = feet[..., 1:] - feet[..., :-1]
    length = np.einsum("fc...,fc...->f...", steps, steps)
    return np.sqrt(length, out=length) * fps


def _strikes(
    feet: NDArray[np.float64],
    fps: float,
    leg_length: NDArray[np.float64],
    step_speed: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Foot strikes of a batch as (foot, gait, landing frame, lowest frame), sorted in that order.

    ``feet`` has shape (2, 3, N, T): the coordinates of the left and right foot trajectories;
    ``leg_length`` (N,) sets the smallest lift that counts as a step; ``step_speed`` is
    ``_step_speed(feet, fps)`` if the caller already has it.
    """
    n_frames = feet.shape[-1]
    height = feet[:, 1]
    if step_speed is None:
        step_speed = _step_speed(feet, fps)
    # Speed at a frame: the slower of the steps into and out of it, so the first frame of a stance
    # (arrived at quickly, left at rest) counts as slow.
    speed = np.empty(height.shape)
    speed[..., 0] = step_speed[..., 0]
    speed[..., -1] = step_speed[..., -1]
    np.minimum(step_speed[..., :-1], step_speed[..., 1:], out=speed[..., 1:-1])

    # Height above the local ground (the foot's lowest point within +-GROUND_WINDOW_S), so a
    # capture whose floor level drifts, or a walk up a slope, keeps every stance near 0; the
    # band is a share of the 95th percentile (nearest rank) of that height.
    ground_half = max(1, math.ceil(GROUND_WINDOW_S * fps))
    half_window = max(1, math.ceil(LOCAL_MIN_S * fps))
    ground, lowest_near = _sliding_mins(
        height, (min(ground_half, n_frames), min(half_window, n_frames))
    )
    lift = np.subtract(height, ground, out=ground)
    rank = math.ceil(0.95 * (n_frames - 1))
    span = np.partition(lift, rank, axis=-1)[..., rank, None]
    # A foot that never rises by MIN_LIFT leg lengths is not stepping (noise while standing).
    span = np.maximum(span, MIN_LIFT * leg_length[None, :, None])
    near_ground = lift <= GROUND_BAND * span
    mean_speed = (np.add.reduce(step_speed, axis=-1) / step_speed.shape[-1])[..., None]
    # Swinging: lifted well off the ground, or moving faster than average clear of it (a clip
    # may begin with a foot already on its way down).
    swinging = (lift > LIFT_BAND * span) | ((speed > mean_speed) & ~near_ground)

    local_min = height <= lowest_near
    # Candidates as flat indices into the (2, N, T) arrays (row = foot * N + gait): one
    # np.flatnonzero, several times faster than np.nonzero on 3-D masks.
    at = np.flatnonzero(local_min & near_ground)
    row = at // n_frames
    # Slow: the foot comes to rest within +-SETTLE_S of the candidate (at heel contact the ankle
    # is often still moving while it is already at its lowest): the sliding minimum of the
    # speed, clipped at the clip's ends (the "nearest" edge rule of a filter).
    reach = max(1, math.ceil(SETTLE_S * fps))
    slowest = _sliding_mins(speed, (reach,))[0].reshape(-1)[at]
    slow = slowest <= SLOW_FRACTION * mean_speed.reshape(-1)[row]
    at, row = at[slow], row[slow]
    if at.size == 0:
        return at, at, at, at

    # A strike needs a swing (a swinging frame) since the previous candidate of the same foot
    # (or since the clip's start for its first): this keeps one strike per stance and none while
    # the subject stands still. The latest swinging frame at or before each candidate, by a
    # binary search among the swinging frames, must come after that bound.
    row_start = row * n_frames
    bound = row_start - 1
    same_row = row[1:] == row[:-1]
    bound[1:] = np.where(same_row, at[:-1], bound[1:])
    swings = np.flatnonzero(swinging)
    latest = np.searchsorted(swings, at, side="right") - 1
    valid = latest >= 0
    valid[valid] = swings[latest[valid]] > bound[valid]
    at, row, row_start = at[valid], row[valid], row_start[valid]
    lowest = at - row_start
    foot_i, gait_i = np.divmod(row, height.shape[1])
    # The strike's time is the landing: the first frame of the run of settled frames (on the
    # ground and at rest) that holds the lowest point. A flat stance with capture noise has its
    # lowest point anywhere in the stance; its landing is sharp.
    settled = near_ground & (speed <= SLOW_FRACTION * mean_speed)
    begins = settled.copy()
    begins[..., 1:] &= ~settled[..., :-1]
    # The run holding a settled lowest frame begins at the last run start at or before it, which
    # lies in the same row (a run at a row's first frame starts there): a binary search among the
    # few run starts instead of a running maximum over every frame.
    starts = np.flatnonzero(begins)
    landing = lowest
    if starts.size:
        first = starts[np.maximum(np.searchsorted(starts, at, side="right") - 1, 0)]
        landing = np.where(settled.reshape(-1)[at], first - row_start, lowest)
    # Too soon after the previous strike of the same foot: a second dip of the same stance.
    if landing.size > 1:
        soon = np.zeros(landing.size, dtype=bool)
        soon[1:] = (
            (gait_i[1:] == gait_i[:-1])
            & (foot_i[1:] == foot_i[:-1])
            & (np.diff(landing) < MIN_SEPARATION_S * fps)
        )
        keep = ~soon
        foot_i, gait_i, landing, lowest = foot_i[keep], gait_i[keep], landing[keep], lowest[keep]
    return foot_i, gait_i, landing, lowest


def stride_and_cycle_batch(
    frames: NDArray[np.float64], fps: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Stride length and gait-cycle time of a batch of equally long clips (compiled).

    Parameters
    ----------
    frames : ndarray, shape (N, T, 16, 3)
        Joint positions in metres, y up.
    fps : float
        Capture rate shared by the batch.

    Returns
    -------
    stride_length : ndarray, shape (N,)
        Metres.
    cycle_time : ndarray, shape (N,)
        Seconds.
    method : ndarray of int, shape (N,)
        Index into ``CYCLE_METHODS`` of the rule that produced each value.

    Notes
    -----
    METHOD.md section 3, features 28 and 29 (paper, Table 2: "stride length", "gait cycle time").

    1. **strikes.** A strike of a foot is a frame where its height is the lowest within
       +-0.25 s, its height above the local ground (the lowest point within +-0.5 s) is in the
       lowest quarter of its typical value (95th percentile, at least 0.04 leg lengths), its
       speed within +-0.1 s drops to at most half the foot's mean speed, and the foot has
       swung since the previous candidate (lifted into the upper half, or faster than its mean
       speed off the ground).
       The strike's time k is its landing (the first frame of the settled run, on the ground
       and at rest, holding the lowest point m); a landing less than 0.4 s after the previous
       one of the same foot is dropped. With strikes (k_0, m_0), (k_1, m_1), ... of one
       foot, stride = mean_i |p_xz[m_{i+1}] - p_xz[m_i]| and
       cycle = mean_i (k_{i+1} - k_i) / fps, pooled over the consecutive pairs of both feet.
    2. **foot_distance** (no foot has two strikes, e.g. a clip shorter than a cycle). The
       left-right foot distance along the heading, d(t) = (p_lfoot - p_rfoot) . forward, swings
       between +step and -step once per cycle. When its maximum and minimum are both interior
       (true extrema: the frames within 0.001 leg lengths of each touch neither end) and differ
       by at least 0.2 leg lengths: stride = max d - min d (the two steps) and
       cycle = 2 |t_max - t_min| (the two extrema, each the centre of its tied frames, are half
       a cycle apart).
    3. **speed.** Otherwise, from the root's mean horizontal speed v and the leg length h (mean
       hip-foot distance), Alexander's relation for human walking (R. McN. Alexander, "The gaits
       of bipedal and quadrupedal animals", Int. J. Robotics Research 3, 1984):
       stride = 2.3 h (v^2 / (g h))^0.3, cycle = stride / v.
    4. **standing.** If v < 0.05 m/s there is no gait cycle to measure: stride 0, cycle 0.

    Every value is finite for every valid gait.
    """
    frames = np.asarray(frames, dtype=np.float64)
    stride, cycle, method, speed_inputs, _ = frame_kernels.stride_and_cycle(
        frames, fps, rule_parameters(fps, frames.shape[1])
    )
    finish_speed_rule(stride, cycle, method, speed_inputs)
    return stride, cycle, method.astype(np.intp)


def stride_and_cycle_numpy(
    frames: NDArray[np.float64], fps: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """``stride_and_cycle_batch`` in whole-array numpy: the reference of the compiled version."""
    return stride_and_cycle_components(to_components(frames), fps)


@functools.lru_cache(maxsize=256)
def rule_parameters(fps: float, n_frames: int) -> NDArray[np.float64]:
    """The thresholds of the rules at this frame rate and clip length, in the slots of
    ``frame_kernels.RULE_SLOTS`` (window sizes in frames, as ``_strikes`` derives them).

    Cached (a request's gait has the frame rate and length of many others), so read-only."""
    values = {
        "ground_half": max(1, math.ceil(GROUND_WINDOW_S * fps)),
        "local_min_half": max(1, math.ceil(LOCAL_MIN_S * fps)),
        "settle_reach": max(1, math.ceil(SETTLE_S * fps)),
        "lift_rank": math.ceil(0.95 * (n_frames - 1)),
        "min_separation_frames": MIN_SEPARATION_S * fps,
        "ground_band": GROUND_BAND,
        "lift_band": LIFT_BAND,
        "slow_fraction": SLOW_FRACTION,
        "min_lift": MIN_LIFT,
        "min_alternation": MIN_ALTERNATION,
        "tie_tolerance": TIE_TOLERANCE,
        "standing_speed": STANDING_SPEED,
        "scale_step": _SCALE_STEP,
    }
    params = np.array([values[slot] for slot in frame_kernels.RULE_SLOTS], dtype=np.float64)
    params.flags.writeable = False
    return params


def finish_speed_rule(
    stride: NDArray[np.float64],
    cycle: NDArray[np.float64],
    method: NDArray[np.int64],
    speed_inputs: NDArray[np.float64],
) -> None:
    """Fill in stride and cycle of the gaits whose rule is "speed" (Alexander's relation), in
    place, from the compiled rules' (leg length, root speed): with numpy's ``power``, as the
    numpy version computes it (a SIMD ``power`` may round differently from libm's ``pow``)."""
    todo = method == CYCLE_METHODS.index("speed")
    if not todo.any():
        return
    safe_h, safe_v = speed_inputs[0, todo], speed_inputs[1, todo]
    alexander = 2.3 * safe_h * (safe_v**2 / (GRAVITY * safe_h)) ** 0.3
    stride[todo] = alexander
    cycle[todo] = alexander / safe_v


def foot_strikes(
    frames: NDArray[np.float64], fps: float
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Every strike of a batch (N, T, 16, 3) as (foot, gait, landing frame, lowest frame),
    foot-major, then gait, then time: rule 1 of ``stride_and_cycle_batch``, compiled."""
    frames = np.asarray(frames, dtype=np.float64)
    strikes = frame_kernels.stride_and_cycle(
        frames, fps, rule_parameters(fps, frames.shape[1]), with_strikes=True
    )[4].astype(np.intp)
    return strikes[0], strikes[1], strikes[2], strikes[3]


def foot_strikes_numpy(
    frames: NDArray[np.float64], fps: float
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """``foot_strikes`` in whole-array numpy: the reference of the compiled version."""
    q = to_components(frames)
    return _strikes(q[_FEET_PAIR], fps, _leg_length(q, _SCALE_STEP))


def stride_and_cycle_components(
    q: NDArray[np.float64],
    fps: float,
    forward: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    *,
    step_speed: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """``stride_and_cycle_numpy`` on frames already in the layout of ``to_components``.

    ``forward`` is the per-frame heading from ``heading_xz(q)``, and ``step_speed`` the feet's
    speed per step, |p[t+1] - p[t]| fps of (left foot, right foot) in shape (2, N, T - 1), if
    the caller has already computed them.
    """
    n_gaits, n_frames = q.shape[2:]
    feet = q[_FEET_PAIR]  # (2, 3, N, T)
    scale = _leg_length(q, _SCALE_STEP)
    foot_i, gait_i, frame_i, lowest = _strikes(feet, fps, scale, step_speed)

    stride: NDArray[np.float64] = np.zeros(n_gaits)
    cycle: NDArray[np.float64] = np.zeros(n_gaits)
    pairs: NDArray[np.float64] = np.zeros(n_gaits)
    if gait_i.size > 1:
        same = (gait_i[1:] == gait_i[:-1]) & (foot_i[1:] == foot_i[:-1])
        owner = gait_i[1:][same]
        px = feet[foot_i, 0, gait_i, lowest]
        pz = feet[foot_i, 2, gait_i, lowest]
        dist = np.hypot(np.diff(px), np.diff(pz))[same]
        dt = np.diff(frame_i)[same] / fps
        pairs = np.bincount(owner, minlength=n_gaits).astype(np.float64)
        stride = np.bincount(owner, weights=dist, minlength=n_gaits).astype(np.float64)
        cycle = np.bincount(owner, weights=dt, minlength=n_gaits).astype(np.float64)
    has_pairs = pairs > 0
    stride = np.divide(stride, pairs, out=np.zeros(n_gaits), where=has_pairs)
    cycle = np.divide(cycle, pairs, out=np.zeros(n_gaits), where=has_pairs)
    method = np.zeros(n_gaits, dtype=np.intp)
    if has_pairs.all():
        return stride, cycle, method

    # Fallbacks, for the gaits without a pair of strikes.
    todo = ~has_pairs
    sub = q[:, :, todo]
    if forward is None:
        fx, fz = heading_xz(sub)
    else:
        fx, fz = forward[0][todo], forward[1][todo]
    leg_length = _leg_length(sub)
    d = (sub[_FEET[0], 0] - sub[_FEET[1], 0]) * fx + (sub[_FEET[0], 2] - sub[_FEET[1], 2]) * fz
    # Each extremum is the centre of the frames within TIE_TOLERANCE leg lengths of it (exact
    # data can have a flat extremum, e.g. double support); it is a true extremum when that run
    # touches neither end of the clip.
    tol = (TIE_TOLERANCE * leg_length)[:, None]
    centres = []
    interior = np.ones(d.shape[0], dtype=bool)
    highest = d >= d.max(axis=-1, keepdims=True) - tol
    lowest = d <= d.min(axis=-1, keepdims=True) + tol
    for near in (highest, lowest):
        first = np.argmax(near, axis=-1)
        last = n_frames - 1 - np.argmax(near[:, ::-1], axis=-1)
        interior &= (first > 0) & (last < n_frames - 1)
        centres.append((first + last) / 2.0)
    swing = d.max(axis=-1) - d.min(axis=-1)
    by_distance = interior & (swing >= MIN_ALTERNATION * leg_length)
    half_cycle = np.abs(centres[0] - centres[1]) / fps

    root_dx = np.diff(sub[_ROOT, 0], axis=-1)
    root_dz = np.diff(sub[_ROOT, 2], axis=-1)
    v = np.sqrt(root_dx * root_dx + root_dz * root_dz).mean(axis=-1) * fps
    walking = v >= STANDING_SPEED
    safe_v = np.where(walking, v, 1.0)
    safe_h = np.maximum(leg_length, 1e-9)
    alexander = 2.3 * safe_h * (safe_v**2 / (GRAVITY * safe_h)) ** 0.3
    speed_stride = np.where(walking, alexander, 0.0)
    speed_cycle = np.where(walking, alexander / safe_v, 0.0)

    stride[todo] = np.where(by_distance, swing, speed_stride)
    cycle[todo] = np.where(by_distance, 2.0 * half_cycle, speed_cycle)
    method[todo] = np.where(
        by_distance,
        CYCLE_METHODS.index("foot_distance"),
        np.where(walking, CYCLE_METHODS.index("speed"), CYCLE_METHODS.index("standing")),
    )
    return stride, cycle, method


def detect_foot_strikes(gait: Gait) -> dict[str, NDArray[np.intp]]:
    """Frame indices of the foot strikes of each foot.

    Parameters
    ----------
    gait : Gait

    Returns
    -------
    dict
        ``{"left": frames, "right": frames}``, each an increasing int array (possibly empty).

    Notes
    -----
    The rule is step 1 of ``stride_and_cycle_batch`` (METHOD.md section 3: a strike is a frame
    where the foot's height reaches a local minimum while its speed is low).
    """
    foot_i, _, frame_i, _ = foot_strikes(gait.frames[None], gait.fps)
    return {"left": frame_i[foot_i == 0], "right": frame_i[foot_i == 1]}


def estimate_gait_cycle(gait: Gait) -> GaitCycleEstimate:
    """Stride length and cycle time of one gait, with the rule that produced them.

    See ``stride_and_cycle_batch`` for the rules (METHOD.md section 3, features 28 and 29).
    """
    stride, cycle, method = stride_and_cycle_batch(gait.frames[None], gait.fps)
    return GaitCycleEstimate(float(stride[0]), float(cycle[0]), CYCLE_METHODS[int(method[0])])
