"""The paper's 29 gait features (METHOD.md section 3; paper, section 4 and Table 2).

``compute_features(gait)`` gives the vector F in the order of ``FEATURE_NAMES``;
``compute_features_many(gaits)`` computes many at once, batching gaits of equal length and frame
rate so the cost per gait is a few vectorised passes over its frames.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from service.core.gait.footstrikes import heading_xz, stride_and_cycle_components, to_components
from service.core.gait.gait import JOINT_INDEX, N_JOINTS, Gait

__all__ = [
    "FEATURE_NAMES",
    "FEATURE_VERSION",
    "N_FEATURES",
    "compute_features",
    "compute_features_many",
    "feature_dict",
    "features_from_frames",
]

FEATURE_NAMES: Final[tuple[str, ...]] = (
    "volume",
    "angle_neck_shoulders",
    "angle_rshoulder_neck_lshoulder",
    "angle_lshoulder_neck_rshoulder",
    "angle_neck_vertical_back",
    "angle_neck_head_back",
    "dist_rhand_root",
    "dist_lhand_root",
    "dist_rfoot_root",
    "dist_lfoot_root",
    "area_hands_neck",
    "area_feet_root",
    "speed_rhand",
    "speed_lhand",
    "speed_head",
    "speed_rfoot",
    "speed_lfoot",
    "accel_rhand",
    "accel_lhand",
    "accel_head",
    "accel_rfoot",
    "accel_lfoot",
    "jerk_rhand",
    "jerk_lhand",
    "jerk_head",
    "jerk_rfoot",
    "jerk_lfoot",
    "stride_length",
    "gait_cycle_time",
)
N_FEATURES: Final = len(FEATURE_NAMES)
# Bump when any feature's definition changes, so stored feature vectors can be recomputed.
FEATURE_VERSION: Final = "1"

_J = JOINT_INDEX


def _in_index_order(*names: str) -> tuple[slice | NDArray[np.intp], NDArray[np.intp]]:
    """A selector of these joints sorted by joint index, and where each named joint sits in it.

    The selector is a slice when the sorted indices are evenly spaced, so that ``q[selector]``
    is a view rather than a copy (the hands, head and feet are every third joint).
    """
    idx = sorted(_J[name] for name in names)
    step = idx[1] - idx[0] if len(idx) > 1 else 1
    even = step > 0 and all(b - a == step for a, b in itertools.pairwise(idx))
    selector: slice | NDArray[np.intp] = (
        slice(idx[0], idx[-1] + 1, step) if even else np.array(idx)
    )
    return selector, np.array([idx.index(_J[name]) for name in names])


# Features 7-10 and 13-27, each named joint's row in the sorted selection.
_DIST_SELECT, _DIST_ORDER = _in_index_order("right_hand", "left_hand", "right_foot", "left_foot")
_MOVING_SELECT, _MOVING_ORDER = _in_index_order(
    "right_hand", "left_hand", "head", "right_foot", "left_foot"
)
# The feet (left, right) within the moving joints: their velocities serve the foot strikes.
_FEET_IN_MOVING: slice | NDArray[np.intp] = _MOVING_ORDER[[4, 3]]
_LEFT_FOOT_ROW, _RIGHT_FOOT_ROW = (int(i) for i in _MOVING_ORDER[[4, 3]])
if _RIGHT_FOOT_ROW == _LEFT_FOOT_ROW + 1:
    _FEET_IN_MOVING = slice(_LEFT_FOOT_ROW, _LEFT_FOOT_ROW + 2)
# Gaits are stacked into batches of about this many frames: big enough to amortise numpy's
# per-call overhead, small enough for the working arrays to stay in the CPU cache.
_BATCH_FRAMES = 4800
# The foot strikes are found for this many chunks at once.
_STRIDE_CHUNKS = 1


def _over_time(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean over the last (time) axis: what ``a.mean(axis=-1)`` computes, bit for bit (the same
    pairwise sum divided by the count), without ``mean``'s per-call Python overhead, which adds
    up over the means of a batch."""
    return np.asarray(np.add.reduce(a, axis=-1) / a.shape[-1])


def _cross_norms(
    a: NDArray[np.float64], b: NDArray[np.float64], out: NDArray[np.float64]
) -> NDArray[np.float64]:
    """|a_k x b_k| of vectors stored (k, 3, ...), written to ``out`` of shape (k, ...).

    Per component c_x = a_y b_z - a_z b_y (and cyclically), then sqrt((c_x^2 + c_y^2) + c_z^2).
    """
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    bx, by, bz = b[:, 0], b[:, 1], b[:, 2]
    cx = np.multiply(ay, bz, out=out)
    cx -= az * by
    cy = az * bx
    cy -= ax * bz
    cz = ax * by
    cz -= ay * bx
    cx *= cx
    cy *= cy
    cx += cy
    cz *= cz
    cx += cz
    return np.sqrt(cx, out=cx)


def _norm(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """|a| of vectors stored (k, 3, ...) component-second, shape (k, ...)."""
    squared = np.einsum("kc...,kc...->k...", a, a)
    return np.sqrt(squared, out=squared)


def features_from_frames(frames: NDArray[np.float64], fps: float) -> NDArray[np.float64]:
    """The 29 features of a batch of equally long clips sharing one frame rate.

    Parameters
    ----------
    frames : ndarray, shape (N, T, 16, 3) or (T, 16, 3)
        Joint positions in metres, y up, canonical joint order (already validated, e.g. the
        ``frames`` of ``Gait`` values), T >= 2.
    fps : float
        Capture rate in frames per second.

    Returns
    -------
    ndarray, shape (N, 29) or (29,)
        In the order of ``FEATURE_NAMES``.

    Notes
    -----
    METHOD.md section 3 (paper, section 4 and Table 2). Per frame t, then averaged over frames:

    - ``volume`` = e_f e_u e_s, the extents (max - min over the 16 joints) along the frame's
      heading-aligned axes: forward f = normalise(((l_hip - r_hip) x up)_xz), up u, side f x u.
    - angles (degrees) between vectors a, b at a vertex: atan2(|a x b|, a . b). This equals
      arccos(a.b / (|a||b|)) but is accurate near 0 and 180 degrees, and a zero-length vector
      (two coincident joints) gives 0 degrees instead of a division by zero.
      ``angle_neck_vertical_back`` = angle between (neck - spine) and up = atan2(|b_xz|, b_y).
    - distances |p_joint - p_root|; triangle areas |(b - a) x (c - a)| / 2.

    Movement, with forward differences v[t] = (p[t+1] - p[t]) fps (t = 0..T-2),
    a[t] = (v[t+1] - v[t]) fps, j[t] = (a[t+1] - a[t]) fps: the mean magnitude over the frames
    where each is defined. A 2-frame clip has no acceleration and a 2- or 3-frame clip no jerk:
    those features are then 0.0 (no change of velocity, resp. acceleration, was observed).

    ``stride_length`` and ``gait_cycle_time``: see
    ``service.core.gait.footstrikes.stride_and_cycle_batch`` (foot strikes, with documented
    fallbacks for clips shorter than a gait cycle; never NaN).
    """
    single = frames.ndim == 3
    out = _features_from_components(to_components(frames[None] if single else frames), fps)
    return out[0].copy() if single else out


def _extent(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """max - min over the first (joint) axis."""
    span = np.maximum.reduce(a, axis=0)
    span -= np.minimum.reduce(a, axis=0)
    return np.asarray(span)


def _box_volume(
    q: NDArray[np.float64], fx: NDArray[np.float64], fz: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Per-frame volume of the bounding box in the heading-aligned axes, shape (N, T).

    Extents along forward f = (fx, 0, fz), up, and side f x up = (-fz, 0, fx): for each axis
    max_j(p_j . a) - min_j(p_j . a) over the 16 joints.
    """
    # Both horizontal projections of all 16 joints in one einsum pass over the x and z planes
    # of q (a view): p . f = x fx + z fz and p . s = x (-fz) + z fx, summed in that order.
    axes = np.empty((2, 2, *fx.shape))
    axes[0, 0] = fx
    axes[0, 1] = fz
    np.negative(fz, out=axes[1, 0])
    axes[1, 1] = fx
    proj = np.einsum("jcnt,acnt->ajnt", q[:, ::2], axes)
    extents = np.maximum.reduce(proj, axis=1)
    extents -= np.minimum.reduce(proj, axis=1)
    box = extents[0]
    box *= _extent(q[:, 1])
    box *= extents[1]
    return box


def _features_from_components(q: NDArray[np.float64], fps: float) -> NDArray[np.float64]:
    """``features_from_frames`` on frames already in the (16, 3, N, T) layout; returns (N, 29)."""
    n_gaits, n_frames = q.shape[2:]
    out = np.empty((N_FEATURES, n_gaits))
    step_speed = np.empty((2, n_gaits, n_frames - 1))
    _frame_features(q, fps, out, step_speed)
    _gait_cycle_features(q, fps, out, step_speed)
    return np.ascontiguousarray(out.T)


def _gait_cycle_features(
    q: NDArray[np.float64],
    fps: float,
    out: NDArray[np.float64],
    step_speed: NDArray[np.float64],
) -> None:
    """Features 28-29 (stride length, gait-cycle time) into rows 27-28 of ``out`` (29, N)."""
    stride, cycle, _ = stride_and_cycle_components(q, fps, step_speed=step_speed)
    out[27] = stride
    out[28] = cycle


def _frame_features(
    q: NDArray[np.float64],
    fps: float,
    out: NDArray[np.float64],
    step_speed: NDArray[np.float64],
) -> None:
    """Features 1-27 (the per-frame means) into rows 0-26 of ``out`` (29, N), and the feet's
    speed per step |p[t+1] - p[t]| fps, (left, right), into ``step_speed`` (2, N, T - 1)."""
    n_gaits, n_frames = q.shape[2:]

    # 1. volume of the heading-aligned bounding box.
    fx, fz = heading_xz(q)
    out[0] = _over_time(_box_volume(q, fx, fz))

    # Operand pairs of the four cross products, stacked (4, 3, N, T) so that one set of passes
    # serves them all: (u, w) of the shoulder triangle at the neck, u = l_sh - neck and
    # w = r_sh - neck; the two triangles (rh - lh, neck - lh) and (rf - lf, root - lf); and
    # (head, back) at the neck, head = head - neck and back = neck - spine.
    neck, root = q[_J["neck"]], q[_J["root"]]
    lhand, lfoot = q[_J["left_hand"]], q[_J["left_foot"]]
    left = np.empty((4, 3, n_gaits, n_frames))
    right = np.empty_like(left)
    u, w, head, back = left[0], right[0], left[3], right[3]
    np.subtract(q[_J["left_shoulder"]], neck, out=u)
    np.subtract(q[_J["right_shoulder"]], neck, out=w)
    np.subtract(q[_J["right_hand"]], lhand, out=left[1])
    np.subtract(neck, lhand, out=right[1])
    np.subtract(q[_J["right_foot"]], lfoot, out=left[2])
    np.subtract(root, lfoot, out=right[2])
    np.subtract(q[_J["head"]], neck, out=head)
    np.subtract(neck, q[_J["spine"]], out=back)
    # Rows: |u x w| (twice the shoulder triangle's area), the two doubled triangle areas,
    # |head x back|, and (row 4) the back's horizontal length |back_xz|.
    sines = np.empty((5, n_gaits, n_frames))
    _cross_norms(left, right, out=sines[:4])
    horizontal = np.multiply(back[0], back[0], out=sines[4])
    horizontal += back[2] * back[2]
    np.sqrt(horizontal, out=horizontal)

    # 11-12. triangle areas |(b - a) x (c - a)| / 2.
    out[10:12] = 0.5 * _over_time(sines[1:3])

    # 2-6. angles atan2(|a x b|, a . b). The shoulder triangle (neck, l_sh, r_sh): with
    # e = l_sh - r_sh = u - w the three corner cross products all have the magnitude |u x w|,
    # so its angles are atan2(|u x w|, (u . w, -(w . e), u . e)). At the neck, head against
    # the back (neck -> head and neck -> spine = -back): atan2(|head x back|, -(head . back));
    # the trunk's tilt from the vertical: atan2(|back_xz|, back_y).
    e = u - w
    cosines = np.empty((5, n_gaits, n_frames))
    np.einsum("c...,c...->...", u, w, out=cosines[0])
    np.einsum("c...,c...->...", w, e, out=cosines[1])
    np.einsum("c...,c...->...", u, e, out=cosines[2])
    np.einsum("c...,c...->...", head, back, out=cosines[3])
    np.negative(cosines[1], out=cosines[1])
    np.negative(cosines[3], out=cosines[3])
    cosines[4] = back[1]
    angles = np.empty((5, n_gaits, n_frames))
    np.arctan2(sines[0], cosines[:3], out=angles[:3])
    np.arctan2(sines[3:], cosines[3:], out=angles[3:])
    mean_angles = np.degrees(_over_time(angles))
    out[1:4] = mean_angles[:3]
    out[5] = mean_angles[3]
    out[4] = mean_angles[4]

    # 7-10. distances to the root (the hands and feet are one strided view of q).
    out[6:10] = _over_time(_norm(q[_DIST_SELECT] - root))[_DIST_ORDER]

    # 13-27. speed, acceleration and jerk magnitudes of hands, head and feet, all five joints in
    # one (5, 3, N, T) view. The differences are taken unscaled and each mean magnitude scaled
    # once: mean|D^n p| fps^n = mean|D^n p fps^n|. The feet's |D p| fps, their speed per frame,
    # is handed on to the foot-strike detection rather than computed again.
    diff = q[_MOVING_SELECT]
    for order in (1, 2, 3):
        rows = slice(12 + 5 * (order - 1), 17 + 5 * (order - 1))
        if n_frames > order:
            diff = diff[..., 1:] - diff[..., :-1]
            magnitude = _norm(diff)
            if order == 1:
                np.multiply(magnitude[_FEET_IN_MOVING], fps, out=step_speed)
            out[rows] = (_over_time(magnitude) * fps**order)[_MOVING_ORDER]
        else:
            out[rows] = 0.0


def compute_features(gait: Gait) -> NDArray[np.float64]:
    """The 29-feature vector F of one gait, in the order of ``FEATURE_NAMES``.

    Parameters
    ----------
    gait : Gait

    Returns
    -------
    ndarray of float64, shape (29,)
        Finite for every valid gait. Angles in degrees, lengths in metres, volume in m^3,
        areas in m^2, speed m/s, acceleration m/s^2, jerk m/s^3, cycle time in seconds.

    Notes
    -----
    METHOD.md section 3 (paper, section 4 and Table 2); the formulas are in
    ``features_from_frames``. Deterministic: the same frames give the same vector, bit for bit.
    """
    return features_from_frames(gait.frames, gait.fps)


def compute_features_many(
    gaits: Iterable[Gait], *, batch_size: int | None = None
) -> NDArray[np.float64]:
    """The feature vectors of many gaits, shape (N, 29), row i for the i-th gait.

    Gaits of equal frame count and frame rate are stacked and computed together, ``batch_size``
    at a time (by default as many as make about 4,800 frames); the result equals
    ``compute_features`` applied to each gait.
    """
    if batch_size is not None and (
        isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1
    ):
        raise ValueError(f"batch_size is {batch_size!r}; expected a positive integer or None")
    items: Sequence[Gait] = list(gaits)
    out = np.empty((len(items), N_FEATURES))
    groups: dict[tuple[int, float], list[int]] = {}
    for i, gait in enumerate(items):
        groups.setdefault((gait.n_frames, gait.fps), []).append(i)
    for (n_frames, fps), members in groups.items():
        # Chunks of about _BATCH_FRAMES frames for the per-frame features, each computed right
        # after its gaits are copied in (while they are in the cache); the foot strikes, whose
        # cost is mostly numpy's per-call overhead, once per up to _STRIDE_CHUNKS chunks.
        chunk = batch_size if batch_size is not None else max(1, _BATCH_FRAMES // n_frames)
        span = chunk * _STRIDE_CHUNKS
        for first in range(0, len(members), span):
            rows = members[first : first + span]
            q = np.empty((N_JOINTS, 3, len(rows), n_frames))
            values = np.empty((N_FEATURES, len(rows)))
            step_speed = np.empty((2, len(rows), n_frames - 1))
            for start in range(0, len(rows), chunk):
                part = slice(start, min(start + chunk, len(rows)))
                # Straight into the computing layout: one strided copy per gait.
                for k, i in enumerate(rows[part], start=start):
                    q[:, :, k, :] = items[i].frames.transpose(1, 2, 0)
                _frame_features(q[:, :, part], fps, values[:, part], step_speed[:, part])
            _gait_cycle_features(q, fps, values, step_speed)
            out[rows] = values.T
    return out


def feature_dict(gait: Gait) -> dict[str, float]:
    """The 29 features of one gait as ``{name: value}``, in the order of ``FEATURE_NAMES``."""
    return dict(zip(FEATURE_NAMES, compute_features(gait).tolist(), strict=True))
