"""Compiled kernels of the 29 gait features (METHOD.md section 3), numba.

* ``frame_values``: a few compiled loops over the consecutive frames of the (16, 3, N, T)
  component layout (which the compiler vectorises) compute what the numpy version needed some
  fifty whole-array passes for: the heading-aligned bounding box, the four cross products and
  five dot products of the angles and areas, the distances to the root, and the speed,
  acceleration and jerk magnitudes.
* ``gait_features``: every feature of a batch in two kernel calls (the heading, the frame
  values and the five angles per frame; then the means over frames and the foot strikes).
* ``arctan2``: the angles' arctangent, a branch-free rational approximation (Cephes' ``atan``)
  that the compiler vectorises: numpy's ``arctan2`` is libm's, one value at a time, on a CPU
  without AVX-512, and cost as much as either kernel.
* ``stride_and_cycle``: the foot strikes and the stride/cycle rules of
  ``footstrikes.stride_and_cycle_batch`` alone (their thresholds arrive as a parameter vector,
  ``RULE_SLOTS``, so that they stay defined and documented in ``footstrikes``).

Every value is computed with exactly the floating-point operations, in exactly the order, of the
numpy expressions they restate (no fused multiply-add, no reassociation: numba compiles without
fast-math; means are numpy's pairwise sums, ``_pairwise_sum``), so the features are the same
bit for bit as the numpy version's (tests: ``test_frame_kernels``, ``test_footstrikes_compiled``
and the reference tests of the features). The exception is the five angles: each frame's
arctangent is within 2 units in the last place of numpy's (``arctan2``), so the angle features
agree with numpy's to about 1e-15 relative; the same frames still give the same features, bit
for bit, on every call and in every batch.

numba is imported on first use, so importing the gait package stays fast for commands that never
compute a feature; ``service.modeling.warmup`` loads the kernels before a server needs them.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from service.core.compiling import njit_kernel
from service.core.gait.gait import JOINT_INDEX
from service.core.per_thread import PerThreadCache

__all__ = [
    "N_VALUE_ROWS",
    "RULE_SLOTS",
    "VALUE_ROWS",
    "arctan2",
    "finite_float64",
    "frame_values",
    "gait_features",
    "stride_and_cycle",
]

_J = JOINT_INDEX
# Rows of the per-frame ``values`` array.
VALUE_ROWS: Final = {
    "volume": 0,
    # |u x w| (u = l_sh - neck, w = r_sh - neck), the doubled areas of (lh, rh, neck) and
    # (lf, rf, root), |head x back| (head = head - neck, back = neck - spine), |back_xz|.
    "sin_shoulders": 1,
    "area_hands_neck": 2,
    "area_feet_root": 3,
    "sin_head_back": 4,
    "back_horizontal": 5,
    # u . w, -(w . e) (e = u - w), u . e, -(head . back), back_y.
    "cos_neck": 6,
    "cos_rshoulder": 7,
    "cos_lshoulder": 8,
    "cos_head_back": 9,
    "back_vertical": 10,
    # |p - root| of the right hand, left hand, right foot, left foot.
    "dist_rhand": 11,
    "dist_lhand": 12,
    "dist_rfoot": 13,
    "dist_lfoot": 14,
}
N_VALUE_ROWS: Final = len(VALUE_ROWS)
# Joint indices as plain ints (compile-time constants for numba).
_NECK: Final = _J["neck"]
_SPINE: Final = _J["spine"]
_HEAD: Final = _J["head"]
_ROOT: Final = _J["root"]
_LEFT_SHOULDER: Final = _J["left_shoulder"]
_RIGHT_SHOULDER: Final = _J["right_shoulder"]
_LEFT_HAND: Final = _J["left_hand"]
_RIGHT_HAND: Final = _J["right_hand"]
_LEFT_FOOT: Final = _J["left_foot"]
_RIGHT_FOOT: Final = _J["right_foot"]
# The moving joints in the order of features 13-17 (and 18-22, 23-27).
_MOVING: Final = (
    _J["right_hand"],
    _J["left_hand"],
    _J["head"],
    _J["right_foot"],
    _J["left_foot"],
)


def _frame_values_py(
    q: NDArray[np.float64],
    fx: NDArray[np.float64],
    fz: NDArray[np.float64],
    values: NDArray[np.float64],
    speed: NDArray[np.float64],
    accel: NDArray[np.float64],
    jerk: NDArray[np.float64],
) -> None:
    """The loops that numba compiles; see ``frame_values``.

    Every loop runs over the frames innermost, so that on a C-contiguous ``q`` each reads and
    writes consecutive doubles and the compiler can vectorise it (SIMD keeps each value's own
    operations and their order, so the results stay those of the numpy expressions)."""
    n_joints = q.shape[0]
    n_gaits = q.shape[2]
    n_frames = q.shape[3]
    neck, spine, head_j, root = _NECK, _SPINE, _HEAD, _ROOT
    lsh, rsh = _LEFT_SHOULDER, _RIGHT_SHOULDER
    lh, rh, lf, rf = _LEFT_HAND, _RIGHT_HAND, _LEFT_FOOT, _RIGHT_FOOT
    # The bounding box's running extremes along forward, up and side, per frame.
    box = np.empty((6, n_frames))
    for n in range(n_gaits):
        # 1. volume: extents along forward (fx, 0, fz), up and side (-fz, 0, fx).
        f_x = fx[n]
        f_z = fz[n]
        x = q[0, 0, n]
        y = q[0, 1, n]
        z = q[0, 2, n]
        for t in range(n_frames):
            along = x[t] * f_x[t] + z[t] * f_z[t]
            side = z[t] * f_x[t] - x[t] * f_z[t]
            box[0, t] = along
            box[1, t] = along
            box[2, t] = side
            box[3, t] = side
            box[4, t] = y[t]
            box[5, t] = y[t]
        for j in range(1, n_joints):
            x = q[j, 0, n]
            y = q[j, 1, n]
            z = q[j, 2, n]
            # Python's max(a, b) and min(a, b) written as selects: numba's builtins compile
            # to compares and branches, these to branch-free maxsd/minsd.
            for t in range(n_frames):
                along = x[t] * f_x[t] + z[t] * f_z[t]
                side = z[t] * f_x[t] - x[t] * f_z[t]
                up = y[t]
                high, low = box[0, t], box[1, t]
                box[0, t] = along if along > high else high
                box[1, t] = along if along < low else low
                high, low = box[2, t], box[3, t]
                box[2, t] = side if side > high else high
                box[3, t] = side if side < low else low
                high, low = box[4, t], box[5, t]
                box[4, t] = up if up > high else high
                box[5, t] = up if up < low else low
        volume = values[0, n]
        for t in range(n_frames):
            volume[t] = ((box[0, t] - box[1, t]) * (box[4, t] - box[5, t])) * (
                box[2, t] - box[3, t]
            )

        # Cross products |a x b| = sqrt((c_x^2 + c_y^2) + c_z^2) and dot products
        # (a_x b_x + a_y b_y) + a_z b_z, in that order.
        for t in range(n_frames):
            nx, ny, nz = q[neck, 0, n, t], q[neck, 1, n, t], q[neck, 2, n, t]
            ux, uy, uz = q[lsh, 0, n, t] - nx, q[lsh, 1, n, t] - ny, q[lsh, 2, n, t] - nz
            wx, wy, wz = q[rsh, 0, n, t] - nx, q[rsh, 1, n, t] - ny, q[rsh, 2, n, t] - nz
            cx = uy * wz - uz * wy
            cy = uz * wx - ux * wz
            cz = ux * wy - uy * wx
            values[1, n, t] = math.sqrt((cx * cx + cy * cy) + cz * cz)
            ex, ey, ez = ux - wx, uy - wy, uz - wz
            values[6, n, t] = (ux * wx + uy * wy) + uz * wz
            values[7, n, t] = -((wx * ex + wy * ey) + wz * ez)
            values[8, n, t] = (ux * ex + uy * ey) + uz * ez
        for t in range(n_frames):
            nx, ny, nz = q[neck, 0, n, t], q[neck, 1, n, t], q[neck, 2, n, t]
            lhx, lhy, lhz = q[lh, 0, n, t], q[lh, 1, n, t], q[lh, 2, n, t]
            ax, ay, az = q[rh, 0, n, t] - lhx, q[rh, 1, n, t] - lhy, q[rh, 2, n, t] - lhz
            bx, by, bz = nx - lhx, ny - lhy, nz - lhz
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            values[2, n, t] = math.sqrt((cx * cx + cy * cy) + cz * cz)
        for t in range(n_frames):
            rx, ry, rz = q[root, 0, n, t], q[root, 1, n, t], q[root, 2, n, t]
            lfx, lfy, lfz = q[lf, 0, n, t], q[lf, 1, n, t], q[lf, 2, n, t]
            ax, ay, az = q[rf, 0, n, t] - lfx, q[rf, 1, n, t] - lfy, q[rf, 2, n, t] - lfz
            bx, by, bz = rx - lfx, ry - lfy, rz - lfz
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            values[3, n, t] = math.sqrt((cx * cx + cy * cy) + cz * cz)
        for t in range(n_frames):
            nx, ny, nz = q[neck, 0, n, t], q[neck, 1, n, t], q[neck, 2, n, t]
            hx, hy, hz = q[head_j, 0, n, t] - nx, q[head_j, 1, n, t] - ny, q[head_j, 2, n, t] - nz
            kx, ky, kz = nx - q[spine, 0, n, t], ny - q[spine, 1, n, t], nz - q[spine, 2, n, t]
            cx = hy * kz - hz * ky
            cy = hz * kx - hx * kz
            cz = hx * ky - hy * kx
            values[4, n, t] = math.sqrt((cx * cx + cy * cy) + cz * cz)
            values[5, n, t] = math.sqrt(kx * kx + kz * kz)
            values[9, n, t] = -((hx * kx + hy * ky) + hz * kz)
            values[10, n, t] = ky
        for k, joint in enumerate((rh, lh, rf, lf)):
            row = values[11 + k, n]
            for t in range(n_frames):
                dx = q[joint, 0, n, t] - q[root, 0, n, t]
                dy = q[joint, 1, n, t] - q[root, 1, n, t]
                dz = q[joint, 2, n, t] - q[root, 2, n, t]
                row[t] = math.sqrt((dx * dx + dy * dy) + dz * dz)

        # 13-27: |D p|, |D^2 p|, |D^3 p| of the moving joints, the differences taken exactly as
        # successive np.diff calls take them (D^2 p[t] = D p[t+1] - D p[t]).
        for k in range(len(_MOVING)):
            joint = _MOVING[k]
            px = q[joint, 0, n]
            py = q[joint, 1, n]
            pz = q[joint, 2, n]
            for t in range(n_frames - 1):
                dx = px[t + 1] - px[t]
                dy = py[t + 1] - py[t]
                dz = pz[t + 1] - pz[t]
                speed[k, n, t] = math.sqrt((dx * dx + dy * dy) + dz * dz)
            for t in range(n_frames - 2):
                dx = (px[t + 2] - px[t + 1]) - (px[t + 1] - px[t])
                dy = (py[t + 2] - py[t + 1]) - (py[t + 1] - py[t])
                dz = (pz[t + 2] - pz[t + 1]) - (pz[t + 1] - pz[t])
                accel[k, n, t] = math.sqrt((dx * dx + dy * dy) + dz * dz)
            for t in range(n_frames - 3):
                dx = ((px[t + 3] - px[t + 2]) - (px[t + 2] - px[t + 1])) - (
                    (px[t + 2] - px[t + 1]) - (px[t + 1] - px[t])
                )
                dy = ((py[t + 3] - py[t + 2]) - (py[t + 2] - py[t + 1])) - (
                    (py[t + 2] - py[t + 1]) - (py[t + 1] - py[t])
                )
                dz = ((pz[t + 3] - pz[t + 2]) - (pz[t + 2] - pz[t + 1])) - (
                    (pz[t + 2] - pz[t + 1]) - (pz[t + 1] - pz[t])
                )
                jerk[k, n, t] = math.sqrt((dx * dx + dy * dy) + dz * dz)


def _to_float64_py(source: NDArray[Any], out: NDArray[np.float64]) -> int:
    """out[...] = source as float64 (exact from float32); returns how many values are not
    finite (x - x is 0 for a finite x, NaN for an infinity or a NaN)."""
    values = source.reshape(source.size)
    copied = out.reshape(out.size)
    not_finite = 0
    for i in range(values.size):
        value = np.float64(values[i])
        copied[i] = value
        not_finite += (value - value) != 0.0
    return not_finite


# ---------------------------------------------------------------------------------------------
# Helpers of the whole-gait kernels below. The kernels call them through the ``_jit_*`` names,
# which ``_kernels()`` binds to their compiled versions before compiling a caller (numba
# resolves a called global when it compiles the caller).


def _block_sum_py(a: NDArray[np.float64], start: int, n: int) -> float:
    """numpy's sum of a block of at most 128 values: sequential below 8 values, else eight
    interleaved accumulators combined pairwise, then the remainder sequentially."""
    if n < 8:
        res = 0.0
        for i in range(start, start + n):
            res += a[i]
        return res
    r0 = a[start]
    r1 = a[start + 1]
    r2 = a[start + 2]
    r3 = a[start + 3]
    r4 = a[start + 4]
    r5 = a[start + 5]
    r6 = a[start + 6]
    r7 = a[start + 7]
    stop = start + n - n % 8
    i = start + 8
    while i < stop:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < start + n:
        res += a[i]
        i += 1
    return res


def _pairwise_sum_py(a: NDArray[np.float64], start: int, n: int) -> float:
    """sum(a[start : start + n]) exactly as ``np.add.reduce`` adds a contiguous row: numpy's
    pairwise summation, blocks of at most 128 values (``_block_sum``) added up by halving the
    row (each half a multiple of 8 long).

    numba's cache does not load recursive functions reliably, so numpy's recursion is unrolled:
    its first two levels as calls (``_pairwise_halves``), which cover rows of up to about 500
    values (a 300-frame gait's) without the allocations of the explicit stack that deeper rows
    take (``_pairwise_stack``)."""
    if n <= 128:
        return _jit_block_sum(a, start, n)
    half = _jit_left_half(n)
    return _jit_pairwise_halves(a, start, half) + _jit_pairwise_halves(a, start + half, n - half)


def _pairwise_halves_py(a: NDArray[np.float64], start: int, n: int) -> float:
    """The second level of ``_pairwise_sum``'s recursion; deeper levels run on a stack."""
    if n <= 128:
        return _jit_block_sum(a, start, n)
    half = _jit_left_half(n)
    return _jit_pairwise_stack(a, start, half) + _jit_pairwise_stack(a, start + half, n - half)


def _left_half_py(n: int) -> int:
    """Where numpy's pairwise sum splits a row of n > 128 values: half, down to a multiple of 8."""
    half = n // 2
    return half - half % 8


def _pairwise_stack_py(a: NDArray[np.float64], start: int, n: int) -> float:
    """``_pairwise_sum`` with numpy's recursion on an explicit stack, for any row length."""
    if n <= 128:
        return _jit_block_sum(a, start, n)
    # Frames of the unrolled recursion: a range, how far its two halves are, the left half's sum.
    starts = np.empty(64, dtype=np.int64)
    sizes = np.empty(64, dtype=np.int64)
    stages = np.empty(64, dtype=np.int64)
    lefts = np.empty(64)
    starts[0], sizes[0], stages[0] = start, n, 0
    top = 1
    returned = 0.0
    while top > 0:
        k = top - 1
        size = sizes[k]
        if size <= 128:
            returned = _jit_block_sum(a, starts[k], size)
            top -= 1
            continue
        half = _jit_left_half(size)
        if stages[k] == 0:  # sum the left half first
            stages[k] = 1
            starts[top], sizes[top], stages[top] = starts[k], half, 0
            top += 1
        elif stages[k] == 1:  # then the right half
            lefts[k] = returned
            stages[k] = 2
            starts[top], sizes[top], stages[top] = starts[k] + half, size - half, 0
            top += 1
        else:
            returned = lefts[k] + returned
            top -= 1
    return returned


def _row_mean_py(a: NDArray[np.float64]) -> float:
    """``np.add.reduce(a) / a.size`` of a contiguous 1-D array, bit for bit."""
    return _jit_pairwise_sum(a, 0, a.size) / a.size


def _has_nan_py(a: NDArray[np.float64]) -> bool:
    """Whether the 1-D ``a`` holds a NaN (one pass, no early exit, so that it vectorises)."""
    found = False
    for t in range(a.size):
        found |= a[t] != a[t]
    return found


def _nan_min_py(a: float, b: float) -> float:
    """``np.minimum(a, b)``: NaN when either is NaN. (``|``, not ``or``: no branch, so that a
    loop of these vectorises.)"""
    return a if ((a <= b) | (a != a)) else b


def _nan_max_py(a: float, b: float) -> float:
    """``np.maximum(a, b)``: NaN when either is NaN (written as ``_nan_min``)."""
    return a if ((a >= b) | (a != a)) else b


def _sliding_min_py(a: NDArray[np.float64], half: int, out: NDArray[np.float64]) -> None:
    """out[t] = min(a[t - half : t + half + 1]), the window clipped at the ends; NaN when the
    window holds a NaN (``footstrikes.sliding_min``).

    The ends are padded with ``half`` +inf; the sparse table m_2s[i] = min(m_s[i], m_s[i + s])
    is built in place up to the largest power of two s <= w = 2 half + 1, and each window is
    covered by the two overlapping runs of s samples at its start and its end. Every pass is an
    element-wise minimum over the row, which the compiler vectorises; a row holding a NaN takes
    ``_sliding_min_nan`` instead, since a vector minimum does not propagate NaN.
    """
    n = a.size
    if _jit_has_nan(a):
        _jit_sliding_min_nan(a, half, out)
        return
    width = 2 * half + 1
    level = np.full(n + 2 * half, np.inf)
    level[half : half + n] = a
    span = 1
    while 2 * span <= width:
        # min(a, b) written as a select (b if b < a else a, as Python's min), which vectorises.
        for i in range(level.size - span):
            here, there = level[i], level[i + span]
            level[i] = there if there < here else here
        span *= 2
    second = width - span
    for t in range(n):
        here, there = level[t], level[t + second]
        out[t] = there if there < here else here


def _sliding_min_nan_py(a: NDArray[np.float64], half: int, out: NDArray[np.float64]) -> None:
    """``_sliding_min`` for a row that holds NaN, propagating it. van Herk / Gil-Werman: on the
    padded row, blocks of w samples get running minima from their left and from their right,
    and each window is one block's right part and the next block's left part."""
    n = a.size
    width = 2 * half + 1
    size = n + 2 * half
    padded = np.full(size, np.inf)
    padded[half : half + n] = a
    from_left = np.empty(size)
    from_right = np.empty(size)
    for first in range(0, size, width):
        last = min(first + width, size) - 1
        from_left[first] = padded[first]
        for i in range(first + 1, last + 1):
            from_left[i] = _jit_nan_min(from_left[i - 1], padded[i])
        from_right[last] = padded[last]
        for i in range(last - 1, first - 1, -1):
            from_right[i] = _jit_nan_min(from_right[i + 1], padded[i])
    for t in range(n):
        out[t] = _jit_nan_min(from_right[t], from_left[t + width - 1])


# Up to this many values above the rank, ``_order_statistic`` keeps them in a sorted buffer.
_MAX_TOP_BUFFER: Final = 32


def _order_statistic_py(a: NDArray[np.float64], rank: int) -> float:
    """``np.partition(a, rank)[rank]``: the value at index ``rank`` of ``a`` sorted (NaN last).

    The foot strikes ask for the 95th percentile's rank, so only the m = size - rank largest
    values matter: for m up to ``_MAX_TOP_BUFFER`` they are kept in a small ascending buffer
    (a value no larger than its smallest is skipped after one comparison), whose smallest is the
    answer. Order statistics are values of ``a`` itself, so this is numpy's answer exactly (of
    tied zeros, either sign may come back, as from numpy's own selection). A row with NaN, or a
    larger m, goes to ``np.partition``."""
    n = a.size
    m = n - rank
    if m > _MAX_TOP_BUFFER or m < 1 or _jit_has_nan(a):
        return np.partition(a, rank)[rank]
    top = np.empty(m)
    for i in range(m):  # insertion sort of the first m values
        value = a[i]
        j = i
        while j > 0 and top[j - 1] > value:
            top[j] = top[j - 1]
            j -= 1
        top[j] = value
    for i in range(m, n):
        value = a[i]
        if value <= top[0]:
            continue
        j = 0  # top[0] drops out; value goes in at its place
        while j + 1 < m and top[j + 1] < value:
            top[j] = top[j + 1]
            j += 1
        top[j] = value
    return top[0]


def _leg_length_py(frames: NDArray[np.float64], n: int, step: int) -> float:
    """``footstrikes._leg_length`` of gait n: the mean hip-to-foot distance of both legs over
    every step-th frame."""
    n_frames = frames.shape[1]
    count = (n_frames + step - 1) // step
    lengths = np.empty(count)
    per_leg = np.empty(2)
    for side in range(2):
        hip = _LEFT_HIP if side == 0 else _RIGHT_HIP
        foot = _LEFT_FOOT if side == 0 else _RIGHT_FOOT
        for k in range(count):
            t = k * step
            dx = frames[n, t, hip, 0] - frames[n, t, foot, 0]
            dy = frames[n, t, hip, 1] - frames[n, t, foot, 1]
            dz = frames[n, t, hip, 2] - frames[n, t, foot, 2]
            lengths[k] = math.sqrt((dx * dx + dy * dy) + dz * dz)
        per_leg[side] = _jit_row_mean(lengths)
    return (per_leg[0] + per_leg[1]) / 2.0


def _heading_py(
    frames: NDArray[np.float64], n: int, fx: NDArray[np.float64], fz: NDArray[np.float64]
) -> None:
    """``footstrikes.heading_xz`` of gait n into fx[n], fz[n]: (-d_z, d_x) / |d| with
    d = left_hip - right_hip; when a frame's hips coincide in plan view, the shoulders stand in
    for them there (and then every frame's |d| is taken with hypot, as numpy does), and +z
    where those coincide too."""
    n_frames = frames.shape[1]
    lh, rh = _LEFT_HIP, _RIGHT_HIP
    any_bad = False
    for t in range(n_frames):
        dx = frames[n, t, lh, 0] - frames[n, t, rh, 0]
        dz = frames[n, t, lh, 2] - frames[n, t, rh, 2]
        norm = math.sqrt(dx * dx + dz * dz)
        if norm <= 1e-9:
            any_bad = True
        fx[n, t] = -dz / norm
        fz[n, t] = dx / norm
    if not any_bad:
        return
    for t in range(n_frames):
        dx = frames[n, t, lh, 0] - frames[n, t, rh, 0]
        dz = frames[n, t, lh, 2] - frames[n, t, rh, 2]
        if math.sqrt(dx * dx + dz * dz) <= 1e-9:
            dx = frames[n, t, _LEFT_SHOULDER, 0] - frames[n, t, _RIGHT_SHOULDER, 0]
            dz = frames[n, t, _LEFT_SHOULDER, 2] - frames[n, t, _RIGHT_SHOULDER, 2]
        norm = math.hypot(dx, dz)
        if norm <= 1e-9:
            dx, dz, norm = 1.0, 0.0, 1.0
        fx[n, t] = -dz / norm
        fz[n, t] = dx / norm


# Slots of the parameter vector of the foot-strike rule (``footstrikes._rule_parameters``): the
# thresholds stay defined, and documented, in ``footstrikes``.
RULE_SLOTS: Final = (
    "ground_half",
    "local_min_half",
    "settle_reach",
    "lift_rank",
    "min_separation_frames",
    "ground_band",
    "lift_band",
    "slow_fraction",
    "min_lift",
    "min_alternation",
    "tie_tolerance",
    "standing_speed",
    "scale_step",
)
_P_GROUND, _P_LOCAL, _P_REACH, _P_RANK, _P_SEPARATION = 0, 1, 2, 3, 4
_P_GROUND_BAND, _P_LIFT_BAND, _P_SLOW, _P_MIN_LIFT = 5, 6, 7, 8
_P_ALTERNATION, _P_TIE, _P_STANDING, _P_SCALE_STEP = 9, 10, 11, 12
# Values of ``method`` (the index into ``footstrikes.CYCLE_METHODS``).
_STRIKES, _FOOT_DISTANCE, _SPEED, _STANDING = 0, 1, 2, 3


def _foot_strikes_py(
    frames: NDArray[np.float64],
    n: int,
    foot: int,
    step_speed: NDArray[np.float64],
    leg_length: float,
    params: NDArray[np.float64],
    landing: NDArray[np.int64],
    lowest: NDArray[np.int64],
) -> int:
    """The strikes of one foot of gait n (``footstrikes._strikes`` for one row): their landing
    and lowest frames into ``landing``/``lowest``; returns how many. ``step_speed`` is that
    foot's |p[t+1] - p[t]| fps, (T - 1,)."""
    n_frames = frames.shape[1]
    joint = _LEFT_FOOT if foot == 0 else _RIGHT_FOOT
    height = np.empty(n_frames)
    speed = np.empty(n_frames)
    for t in range(n_frames):
        height[t] = frames[n, t, joint, 1]
    speed[0] = step_speed[0]
    speed[n_frames - 1] = step_speed[n_frames - 2]
    for t in range(1, n_frames - 1):
        speed[t] = _jit_nan_min(step_speed[t - 1], step_speed[t])

    ground = np.empty(n_frames)
    lowest_near = np.empty(n_frames)
    _jit_sliding_min(height, min(int(params[_P_GROUND]), n_frames), ground)
    _jit_sliding_min(height, min(int(params[_P_LOCAL]), n_frames), lowest_near)
    lift = np.empty(n_frames)
    for t in range(n_frames):
        lift[t] = height[t] - ground[t]
    span = _jit_order_statistic(lift, int(params[_P_RANK]))
    span = _jit_nan_max(span, params[_P_MIN_LIFT] * leg_length)
    near_limit = params[_P_GROUND_BAND] * span
    lift_limit = params[_P_LIFT_BAND] * span
    mean_speed = _jit_row_mean(step_speed)
    slow_limit = params[_P_SLOW] * mean_speed
    slowest = np.empty(n_frames)
    _jit_sliding_min(speed, int(params[_P_REACH]), slowest)

    # One pass in time: candidates (lowest within the window, near the ground, coming to rest),
    # each needing a swinging frame since the previous candidate; its landing is the start of
    # the settled run that holds it.
    count = 0
    previous_candidate = -1
    latest_swing = -1
    run_start = -1
    for t in range(n_frames):
        near = lift[t] <= near_limit
        if lift[t] > lift_limit or (speed[t] > mean_speed and not near):
            latest_swing = t
        settled = near and speed[t] <= slow_limit
        if settled and (t == 0 or not (lift[t - 1] <= near_limit and speed[t - 1] <= slow_limit)):
            run_start = t
        if not (height[t] <= lowest_near[t] and near and slowest[t] <= slow_limit):
            continue
        if latest_swing > previous_candidate:
            landing[count] = run_start if settled else t
            lowest[count] = t
            count += 1
        previous_candidate = t

    # A landing too soon after the previous strike's (kept or not) is a second dip of a stance.
    kept = 0
    previous_landing = -1
    for k in range(count):
        this_landing = landing[k]
        too_soon = k > 0 and this_landing - previous_landing < params[_P_SEPARATION]
        previous_landing = this_landing
        if too_soon:
            continue
        landing[kept] = this_landing
        lowest[kept] = lowest[k]
        kept += 1
    return kept


def _gait_cycle_py(
    frames: NDArray[np.float64],
    fps: float,
    params: NDArray[np.float64],
    step_speed: NDArray[np.float64],
    fx: NDArray[np.float64],
    fz: NDArray[np.float64],
    stride: NDArray[np.float64],
    cycle: NDArray[np.float64],
    method: NDArray[np.int64],
    speed_inputs: NDArray[np.float64],
    strikes: NDArray[np.int64],
) -> int:
    """Features 28-29 of each gait (``footstrikes.stride_and_cycle_batch``'s rules), into
    ``stride``, ``cycle`` and ``method`` (N,).

    ``step_speed`` (2, N, T - 1) holds the feet's |p[t+1] - p[t]| fps (left, right) and fx, fz
    (N, T) the heading. For a gait whose rule is "speed", ``speed_inputs[:, n]`` receives the
    leg length and root speed of Alexander's relation, which the caller evaluates with numpy's
    ``power`` (so that the value is numpy's to the bit); stride and cycle are left unset there.
    When ``strikes`` (4, capacity) has room, it receives (foot, gait, landing, lowest) of every
    strike, foot-major then gait then time; returns the number of strikes.
    """
    n_gaits = frames.shape[0]
    n_frames = frames.shape[1]
    landing = np.empty(n_frames, dtype=np.int64)
    lowest = np.empty(n_frames, dtype=np.int64)
    pairs = np.zeros(n_gaits)
    stride_sum = np.zeros(n_gaits)
    cycle_sum = np.zeros(n_gaits)
    scale = np.empty(n_gaits)
    for n in range(n_gaits):
        scale[n] = _jit_leg_length(frames, n, int(params[_P_SCALE_STEP]))
    n_strikes = 0
    # Foot-major, then gait: the order in which numpy's bincount adds up each gait's pairs.
    for foot in range(2):
        joint = _LEFT_FOOT if foot == 0 else _RIGHT_FOOT
        for n in range(n_gaits):
            count = _jit_foot_strikes(
                frames, n, foot, step_speed[foot, n], scale[n], params, landing, lowest
            )
            for k in range(count):
                if n_strikes < strikes.shape[1]:
                    strikes[0, n_strikes] = foot
                    strikes[1, n_strikes] = n
                    strikes[2, n_strikes] = landing[k]
                    strikes[3, n_strikes] = lowest[k]
                n_strikes += 1
                if k == 0:
                    continue
                dx = frames[n, lowest[k], joint, 0] - frames[n, lowest[k - 1], joint, 0]
                dz = frames[n, lowest[k], joint, 2] - frames[n, lowest[k - 1], joint, 2]
                pairs[n] += 1.0
                stride_sum[n] += math.hypot(dx, dz)
                cycle_sum[n] += (landing[k] - landing[k - 1]) / fps
    distance = np.empty(n_frames)
    root_step = np.empty(n_frames - 1)
    for n in range(n_gaits):
        if pairs[n] > 0:
            stride[n] = stride_sum[n] / pairs[n]
            cycle[n] = cycle_sum[n] / pairs[n]
            method[n] = _STRIKES
            continue
        _jit_gait_cycle_fallback(
            frames, n, fps, params, fx, fz, distance, root_step, stride, cycle, method, speed_inputs
        )
    return n_strikes


def _gait_cycle_fallback_py(
    frames: NDArray[np.float64],
    n: int,
    fps: float,
    params: NDArray[np.float64],
    fx: NDArray[np.float64],
    fz: NDArray[np.float64],
    distance: NDArray[np.float64],
    root_step: NDArray[np.float64],
    stride: NDArray[np.float64],
    cycle: NDArray[np.float64],
    method: NDArray[np.int64],
    speed_inputs: NDArray[np.float64],
) -> None:
    """Rules 2-4 of ``stride_and_cycle_batch`` for gait n, which has no pair of strikes."""
    n_frames = frames.shape[1]
    leg_length = _jit_leg_length(frames, n, 1)
    lf, rf = _LEFT_FOOT, _RIGHT_FOOT
    highest_d = -np.inf
    lowest_d = np.inf
    for t in range(n_frames):
        d = (frames[n, t, lf, 0] - frames[n, t, rf, 0]) * fx[n, t] + (
            frames[n, t, lf, 2] - frames[n, t, rf, 2]
        ) * fz[n, t]
        distance[t] = d
        highest_d = _jit_nan_max(highest_d, d)
        lowest_d = _jit_nan_min(lowest_d, d)
    # Each extremum is the centre of the frames tied with it; a true extremum touches neither end.
    tolerance = params[_P_TIE] * leg_length
    high_limit = highest_d - tolerance
    low_limit = lowest_d + tolerance
    high_first, high_last, low_first, low_last = -1, -1, -1, -1
    for t in range(n_frames):
        if distance[t] >= high_limit:
            high_last = t
            if high_first < 0:
                high_first = t
        if distance[t] <= low_limit:
            low_last = t
            if low_first < 0:
                low_first = t
    # No tied frame at all (a NaN extremum): numpy's argmax of an all-False row gives 0 and T - 1.
    if high_first < 0:
        high_first, high_last = 0, n_frames - 1
    if low_first < 0:
        low_first, low_last = 0, n_frames - 1
    interior = (
        high_first > 0 and high_last < n_frames - 1 and low_first > 0 and low_last < n_frames - 1
    )
    swing = highest_d - lowest_d
    if interior and swing >= params[_P_ALTERNATION] * leg_length:
        half_cycle = abs((high_first + high_last) / 2.0 - (low_first + low_last) / 2.0) / fps
        stride[n] = swing
        cycle[n] = 2.0 * half_cycle
        method[n] = _FOOT_DISTANCE
        return
    for t in range(n_frames - 1):
        dx = frames[n, t + 1, _ROOT, 0] - frames[n, t, _ROOT, 0]
        dz = frames[n, t + 1, _ROOT, 2] - frames[n, t, _ROOT, 2]
        root_step[t] = math.sqrt(dx * dx + dz * dz)
    root_speed = _jit_row_mean(root_step) * fps
    if root_speed >= params[_P_STANDING]:
        method[n] = _SPEED
        speed_inputs[0, n] = _jit_nan_max(leg_length, 1e-9)
        speed_inputs[1, n] = root_speed
        return
    stride[n] = 0.0
    cycle[n] = 0.0
    method[n] = _STANDING


def _stride_and_cycle_py(
    frames: NDArray[np.float64],
    fps: float,
    params: NDArray[np.float64],
    stride: NDArray[np.float64],
    cycle: NDArray[np.float64],
    method: NDArray[np.int64],
    speed_inputs: NDArray[np.float64],
    strikes: NDArray[np.int64],
) -> int:
    """``_gait_cycle`` with the feet's step speeds and the heading computed here."""
    n_gaits = frames.shape[0]
    n_frames = frames.shape[1]
    step_speed = np.empty((2, n_gaits, n_frames - 1))
    for foot in range(2):
        joint = _LEFT_FOOT if foot == 0 else _RIGHT_FOOT
        for n in range(n_gaits):
            for t in range(n_frames - 1):
                dx = frames[n, t + 1, joint, 0] - frames[n, t, joint, 0]
                dy = frames[n, t + 1, joint, 1] - frames[n, t, joint, 1]
                dz = frames[n, t + 1, joint, 2] - frames[n, t, joint, 2]
                step_speed[foot, n, t] = math.sqrt((dx * dx + dy * dy) + dz * dz) * fps
    fx = np.empty((n_gaits, n_frames))
    fz = np.empty((n_gaits, n_frames))
    for n in range(n_gaits):
        _jit_heading(frames, n, fx, fz)
    return _jit_gait_cycle(
        frames, fps, params, step_speed, fx, fz, stride, cycle, method, speed_inputs, strikes
    )


def _frame_stage_py(
    frames: NDArray[np.float64],
    fx: NDArray[np.float64],
    fz: NDArray[np.float64],
    values: NDArray[np.float64],
    speed: NDArray[np.float64],
    accel: NDArray[np.float64],
    jerk: NDArray[np.float64],
    angles: NDArray[np.float64],
    components: NDArray[np.float64],
) -> None:
    """The heading (fx, fz: (N, T)) and ``_frame_values`` of ``frames`` (N, T, 16, 3), run on
    its copy in the (16, 3, N, T) layout (``components``, the caller's workspace); and the five
    angles per frame in ``angles`` (5, N, T), in radians: atan2 of |u x w| over each of the
    shoulder triangle's three dot products, of |head x back| over -(head . back), and of
    |back_xz| over back_y (``values`` rows sin_* and cos_neck..back_vertical)."""
    n_gaits, n_frames = frames.shape[:2]
    for n in range(n_gaits):
        _jit_heading(frames, n, fx, fz)
    # The (16, 3, N, T) copy costs less than the frame values gain from its consecutive frames.
    for n in range(n_gaits):
        for t in range(n_frames):
            for j in range(frames.shape[2]):
                for c in range(3):
                    components[j, c, n, t] = frames[n, t, j, c]
    _jit_frame_values(components, fx, fz, values, speed, accel, jerk)
    for n in range(n_gaits):
        for k in range(3):
            for t in range(n_frames):
                angles[k, n, t] = _jit_atan2(values[1, n, t], values[6 + k, n, t])
        for t in range(n_frames):
            angles[3, n, t] = _jit_atan2(values[4, n, t], values[9, n, t])
        for t in range(n_frames):
            angles[4, n, t] = _jit_atan2(values[5, n, t], values[10, n, t])


# Cephes' atan (double precision, peak relative error 2.2e-16 on [-10, 10]): atan(u) =
# u + u * z * P(z) / Q(z), z = u**2, on |u| <= 0.66 after reduction by tan(3 pi / 8) and 0.66.
_ATAN_P: Final = (
    -8.750608600031904122785e-1,
    -1.615753718733365076637e1,
    -7.500855792314704667340e1,
    -1.228866684490136173410e2,
    -6.485021904942025371773e1,
)
_ATAN_Q: Final = (
    2.485846490142306297962e1,
    1.650270098316988542046e2,
    4.328810604912902668951e2,
    4.853903996359136964868e2,
    1.945506571482613964425e2,
)
_TAN_3PI_8: Final = 2.41421356237309504880
_PI: Final = 3.14159265358979323846
_PI_2: Final = 1.57079632679489661923
_PI_4: Final = 0.78539816339744830962
# pi/2 minus its nearest double: added back after the reduction, as Cephes does.
_PI_2_LOW_BITS: Final = 6.123233995736765886130e-17


def _atan2_py(y: float, x: float) -> float:
    """atan2(y, x) within 2 units in the last place of numpy's, with C99's special values
    (signed zeros: atan2(0, -0) = pi; infinities: atan2(inf, -inf) = 3 pi / 4; NaN in, NaN
    out). Every branch is a select, so that a loop of calls vectorises."""
    p0, p1, p2, p3, p4 = _ATAN_P
    q0, q1, q2, q3, q4 = _ATAN_Q
    ax = abs(x)
    ay = abs(y)
    # t = |y| / |x| in [0, inf], also where that division is 0/0 or inf/inf, as C99 defines it.
    t = (0.0 if ax == ax else ax) if ay == 0.0 else (1.0 if ay == ax else ay / ax)
    high = t > _TAN_3PI_8
    middle = t > 0.66
    u = -1.0 / t if high else ((t - 1.0) / (t + 1.0) if middle else t)
    base = _PI_2 if high else (_PI_4 if middle else 0.0)
    low_bits = _PI_2_LOW_BITS if high else (0.5 * _PI_2_LOW_BITS if middle else 0.0)
    z = u * u
    p = (((p0 * z + p1) * z + p2) * z + p3) * z + p4
    q = ((((z + q0) * z + q1) * z + q2) * z + q3) * z + q4
    angle = base + ((u * (z * p / q) + u) + low_bits)  # atan(|y| / |x|) in [0, pi/2]
    angle = _PI - angle if math.copysign(1.0, x) < 0.0 else angle
    return math.copysign(angle, y)


def _arctan2_py(y: NDArray[np.float64], x: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """``_atan2`` of each pair of the 1-D arrays ``y`` and ``x`` into ``out``."""
    for i in range(out.shape[0]):
        out[i] = _jit_atan2(y[i], x[i])


def _feature_stage_py(
    frames: NDArray[np.float64],
    fps: float,
    fps_powers: NDArray[np.float64],
    params: NDArray[np.float64],
    values: NDArray[np.float64],
    angles: NDArray[np.float64],
    speed: NDArray[np.float64],
    accel: NDArray[np.float64],
    jerk: NDArray[np.float64],
    fx: NDArray[np.float64],
    fz: NDArray[np.float64],
    out: NDArray[np.float64],
    method: NDArray[np.int64],
    speed_inputs: NDArray[np.float64],
) -> int:
    """All 29 features of each gait into ``out`` (N, 29), from ``_frame_stage``'s arrays and
    the five angles per frame (5, N, T; in the order of feature columns 2, 3, 4, 6, 5).

    The means are numpy's pairwise sums, ``fps_powers`` holds fps, fps**2 and fps**3 as Python
    computes them, and features 28-29 are ``_gait_cycle``. A gait whose stride rule is "speed"
    is finished by the caller (see ``_gait_cycle``); returns how many gaits need that.
    """
    n_gaits = frames.shape[0]
    n_frames = frames.shape[1]
    moving = len(_MOVING)
    for n in range(n_gaits):
        out[n, 0] = _jit_row_mean(values[0, n])
        for k in range(4):  # distances of the hands and feet to the root
            out[n, 6 + k] = _jit_row_mean(values[11 + k, n])
        for k in range(2):  # the two triangle areas, |(b - a) x (c - a)| / 2
            out[n, 10 + k] = 0.5 * _jit_row_mean(values[2 + k, n])
        for k in range(3):  # the shoulder triangle's corners
            out[n, 1 + k] = _jit_row_mean(angles[k, n]) * _DEGREES_PER_RADIAN
        out[n, 5] = _jit_row_mean(angles[3, n]) * _DEGREES_PER_RADIAN
        out[n, 4] = _jit_row_mean(angles[4, n]) * _DEGREES_PER_RADIAN
        for k in range(moving):
            out[n, 12 + k] = _jit_row_mean(speed[k, n]) * fps_powers[0] if n_frames > 1 else 0.0
            out[n, 17 + k] = _jit_row_mean(accel[k, n]) * fps_powers[1] if n_frames > 2 else 0.0
            out[n, 22 + k] = _jit_row_mean(jerk[k, n]) * fps_powers[2] if n_frames > 3 else 0.0

    # The feet's speed per step (rows 4 and 3 of ``speed``: left foot, right foot) serves the
    # foot strikes rather than being computed again.
    step_speed = np.empty((2, n_gaits, n_frames - 1))
    for n in range(n_gaits):
        for t in range(n_frames - 1):
            step_speed[0, n, t] = speed[4, n, t] * fps
            step_speed[1, n, t] = speed[3, n, t] * fps
    stride = np.empty(n_gaits)
    cycle = np.empty(n_gaits)
    no_strikes = np.empty((4, 0), dtype=np.int64)
    _jit_gait_cycle(
        frames, fps, params, step_speed, fx, fz, stride, cycle, method, speed_inputs, no_strikes
    )
    n_speed_rule = 0
    for n in range(n_gaits):
        out[n, 27] = stride[n]
        out[n, 28] = cycle[n]
        n_speed_rule += method[n] == _SPEED
    return n_speed_rule


# np.degrees multiplies by this constant (numpy's rad2deg: x * (180 / pi)).
_DEGREES_PER_RADIAN: Final = 180.0 / math.pi
_LEFT_HIP: Final = _J["left_hip"]
_RIGHT_HIP: Final = _J["right_hip"]

# Compiled versions, bound by ``_kernels()``; the kernels above call these names.
_jit_to_float64: Any = None
_jit_block_sum: Any = None
_jit_left_half: Any = None
_jit_pairwise_stack: Any = None
_jit_pairwise_halves: Any = None
_jit_pairwise_sum: Any = None
_jit_row_mean: Any = None
_jit_nan_min: Any = None
_jit_nan_max: Any = None
_jit_has_nan: Any = None
_jit_sliding_min: Any = None
_jit_sliding_min_nan: Any = None
_jit_leg_length: Any = None
_jit_order_statistic: Any = None
_jit_heading: Any = None
_jit_frame_values: Any = None
_jit_atan2: Any = None
_jit_arctan2: Any = None
_jit_foot_strikes: Any = None
_jit_gait_cycle_fallback: Any = None
_jit_gait_cycle: Any = None
_jit_stride_and_cycle: Any = None
_jit_frame_stage: Any = None
_jit_feature_stage: Any = None
_build_lock = threading.Lock()


def _kernels() -> None:
    """Compile (or load from numba's cache) every kernel of this module, callees first."""
    global _jit_to_float64, _jit_block_sum, _jit_left_half, _jit_pairwise_stack
    global _jit_pairwise_halves, _jit_pairwise_sum, _jit_row_mean, _jit_nan_min, _jit_nan_max
    global _jit_sliding_min, _jit_sliding_min_nan, _jit_leg_length, _jit_heading
    global _jit_order_statistic, _jit_has_nan
    global _jit_frame_values, _jit_atan2, _jit_arctan2, _jit_foot_strikes
    global _jit_gait_cycle_fallback, _jit_gait_cycle, _jit_stride_and_cycle
    global _jit_frame_stage, _jit_feature_stage
    if _jit_feature_stage is not None:
        return
    with _build_lock:
        if _jit_feature_stage is not None:
            return

        def jit(function: Callable[..., Any], **extra: Any) -> Any:
            # numpy's error model: x / 0 is inf or NaN, as in the numpy version, not an error.
            return njit_kernel(function, nogil=True, error_model="numpy", **extra)

        _jit_to_float64 = jit(_to_float64_py)
        _jit_block_sum = jit(_block_sum_py)
        _jit_left_half = jit(_left_half_py, inline="always")
        _jit_pairwise_stack = jit(_pairwise_stack_py)
        _jit_pairwise_halves = jit(_pairwise_halves_py)
        _jit_pairwise_sum = jit(_pairwise_sum_py)
        _jit_row_mean = jit(_row_mean_py)
        # Inlined where called: a call per comparison would cost more than the comparison.
        _jit_nan_min = jit(_nan_min_py, inline="always")
        _jit_nan_max = jit(_nan_max_py, inline="always")
        _jit_has_nan = jit(_has_nan_py, inline="always")
        _jit_sliding_min_nan = jit(_sliding_min_nan_py)
        _jit_sliding_min = jit(_sliding_min_py)
        _jit_leg_length = jit(_leg_length_py)
        _jit_order_statistic = jit(_order_statistic_py)
        _jit_heading = jit(_heading_py)
        _jit_frame_values = jit(_frame_values_py)
        # Inlined into the frame stage's loops, which then vectorise.
        _jit_atan2 = jit(_atan2_py, inline="always")
        _jit_arctan2 = jit(_arctan2_py)
        _jit_foot_strikes = jit(_foot_strikes_py)
        _jit_gait_cycle_fallback = jit(_gait_cycle_fallback_py)
        _jit_gait_cycle = jit(_gait_cycle_py)
        _jit_stride_and_cycle = jit(_stride_and_cycle_py)
        _jit_frame_stage = jit(_frame_stage_py)
        # Bound last: it is the flag that the others are ready.
        _jit_feature_stage = jit(_feature_stage_py)


def frame_values(
    q: NDArray[np.float64], fx: NDArray[np.float64], fz: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per-frame values of a batch of gaits in the (16, 3, N, T) component layout.

    Parameters
    ----------
    q : ndarray, shape (16, 3, N, T)
        Joint positions, component-major (``footstrikes.to_components``).
    fx, fz : ndarray, shape (N, T)
        The unit heading per frame (``footstrikes.heading_xz``).

    Returns
    -------
    values : ndarray, shape (15, N, T)
        Rows as in ``VALUE_ROWS``.
    speed, accel, jerk : ndarray, shapes (5, N, T - 1), (5, N, T - 2), (5, N, T - 3)
        |D p|, |D^2 p|, |D^3 p| (unscaled differences) of the right hand, left hand, head,
        right foot and left foot; a clip too short for an order gives an empty array.
    """
    _kernels()
    n_gaits, n_frames = q.shape[2:]
    values = np.empty((N_VALUE_ROWS, n_gaits, n_frames))
    moving = len(_MOVING)
    speed = np.empty((moving, n_gaits, max(n_frames - 1, 0)))
    accel = np.empty((moving, n_gaits, max(n_frames - 2, 0)))
    jerk = np.empty((moving, n_gaits, max(n_frames - 3, 0)))
    _jit_frame_values(
        np.ascontiguousarray(q),
        np.ascontiguousarray(fx),
        np.ascontiguousarray(fz),
        values,
        speed,
        accel,
        jerk,
    )
    return values, speed, accel, jerk


def arctan2(y: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """The kernels' arctangent of y / x, elementwise (same-shape float64 arrays), in radians:
    what the five angle features are computed with, for tests and comparisons."""
    _kernels()
    y = np.ascontiguousarray(y, dtype=np.float64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    if y.shape != x.shape:
        raise ValueError(f"y has the shape {y.shape} and x {x.shape}; expected the same shape")
    out = np.empty(y.shape)
    _jit_arctan2(y.reshape(-1), x.reshape(-1), out.reshape(-1))
    return out


def finite_float64(source: NDArray[Any]) -> NDArray[np.float64] | None:
    """A C-contiguous float64 copy of ``source`` (C-contiguous float32 or float64 in native
    byte order), or None when a value is not finite: numpy's conversion and its finiteness
    check (``validate_frames``) in one compiled pass, for a request's frames."""
    _kernels()
    out = np.empty(source.shape)
    return None if _jit_to_float64(source, out) else out


def _read_only(frames: NDArray[np.float64]) -> NDArray[np.float64]:
    """``frames`` as a C-contiguous, read-only float64 array: the one argument type the kernels
    are compiled for (a ``Gait``'s frames already are; anything else is copied or viewed)."""
    frames = np.ascontiguousarray(frames, dtype=np.float64)
    if frames.flags.writeable:
        frames = frames.view()
        frames.flags.writeable = False
    return frames


class _Workspace:
    """The working arrays of ``gait_features`` for one batch shape, kept per thread and reused:
    a request's gait has the shape of the last one, and warm, already allocated arrays save
    the allocations and the cache misses of fresh ones."""

    def __init__(self, n_gaits: int, n_frames: int) -> None:
        moving = len(_MOVING)
        self.fx = np.empty((n_gaits, n_frames))
        self.fz = np.empty((n_gaits, n_frames))
        self.values = np.empty((N_VALUE_ROWS, n_gaits, n_frames))
        self.speed = np.empty((moving, n_gaits, max(n_frames - 1, 0)))
        self.accel = np.empty((moving, n_gaits, max(n_frames - 2, 0)))
        self.jerk = np.empty((moving, n_gaits, max(n_frames - 3, 0)))
        self.angles = np.empty((5, n_gaits, n_frames))
        self.components = np.empty((16, 3, n_gaits, n_frames))
        self.method = np.empty(n_gaits, dtype=np.int64)
        self.speed_inputs = np.zeros((2, n_gaits))
        self.fps_powers = np.empty(3)


# This thread's workspace per (n_gaits, n_frames), made on first use.
_workspaces: PerThreadCache[tuple[int, int], _Workspace] = PerThreadCache(
    lambda shape: _Workspace(*shape)
)


def gait_features(
    frames: NDArray[np.float64], fps: float, params: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64] | None]:
    """The 29 features of a batch (N, T, 16, 3), T >= 2, sharing one frame rate.

    ``params`` is the foot-strike rule in the slots of ``RULE_SLOTS``. Returns the (N, 29)
    features, the stride rule of each gait (index into ``footstrikes.CYCLE_METHODS``) and,
    when some gait's rule is "speed", the (2, N) inputs of Alexander's relation for them
    (whose features 28-29 the caller still has to fill in), else None.

    Two kernel calls: the frame stage (heading, per-frame values, angles) and the feature
    stage. ``params`` must be read-only (``footstrikes.rule_parameters`` is).
    """
    _kernels()
    frames = _read_only(frames)
    n_gaits, n_frames = frames.shape[:2]
    space = _workspaces.get((n_gaits, n_frames))
    _jit_frame_stage(
        frames, space.fx, space.fz, space.values, space.speed, space.accel, space.jerk,
        space.angles, space.components,
    )  # fmt: skip
    out = np.empty((n_gaits, 29))
    space.fps_powers[:] = (fps**1, fps**2, fps**3)
    n_speed_rule = _jit_feature_stage(
        frames, fps, space.fps_powers, params, space.values, space.angles,
        space.speed, space.accel, space.jerk, space.fx, space.fz, out, space.method,
        space.speed_inputs,
    )  # fmt: skip
    method = space.method.copy()
    return out, method, space.speed_inputs.copy() if n_speed_rule else None


def stride_and_cycle(
    frames: NDArray[np.float64],
    fps: float,
    params: NDArray[np.float64],
    *,
    with_strikes: bool = False,
) -> tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.int64],
    NDArray[np.float64],
    NDArray[np.int64],
]:
    """Features 28-29 of a batch (N, T, 16, 3): (stride, cycle, method, speed_inputs, strikes).

    As ``gait_features`` for those two columns; ``strikes`` is (4, S): foot, gait, landing
    frame and lowest frame of every strike (empty unless ``with_strikes``).
    """
    _kernels()
    n_gaits, n_frames = frames.shape[:2]
    stride = np.empty(n_gaits)
    cycle = np.empty(n_gaits)
    method = np.empty(n_gaits, dtype=np.int64)
    speed_inputs = np.zeros((2, n_gaits))
    # A foot strikes at most once per frame.
    strikes = np.empty((4, 2 * n_gaits * n_frames if with_strikes else 0), dtype=np.int64)
    count = _jit_stride_and_cycle(
        _read_only(frames), fps, _read_only(params), stride, cycle, method, speed_inputs, strikes
    )
    return stride, cycle, method, speed_inputs, strikes[:, :count]
