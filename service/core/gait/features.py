"""The paper's 29 gait features (METHOD.md section 3; paper, section 4 and Table 2).

``compute_features(gait)`` gives the vector F in the order of ``FEATURE_NAMES``;
``compute_features_many(gaits)`` computes many at once, batching gaits of equal length and frame
rate so the cost per gait is a few vectorised passes over its frames.
"""

from __future__ import annotations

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
_DIST_JOINTS = np.array([_J["right_hand"], _J["left_hand"], _J["right_foot"], _J["left_foot"]])
_MOVING_JOINTS = np.array([_J["right_hand"], _J["left_hand"], _J["head"], _J["right_foot"],
                           _J["left_foot"]])
# Gaits are stacked into batches of about this many frames: big enough to amortise numpy's
# per-call overhead, small enough for the working arrays to stay in the CPU cache.
_BATCH_FRAMES = 4800
# From this many frames in a batch on, the box volume, distances and movement are computed joint
# by joint (see _box_volume): both ways give the same numbers, this is only about speed.
_LOOP_FRAMES = 2048


def _over_time(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean over the last (time) axis: what ``a.mean(axis=-1)`` computes, bit for bit (the same
    pairwise sum divided by the count), without ``mean``'s per-call Python overhead, which adds
    up over the ~30 means of a batch."""
    return np.asarray(np.add.reduce(a, axis=-1) / a.shape[-1])


def _dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Dot product of vectors stored component-first, shape (3, ...)."""
    return np.asarray(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


def _cross_norm(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """|a x b| of vectors stored component-first, shape (3, ...)."""
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    return np.asarray(np.sqrt(cx * cx + cy * cy + cz * cz))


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


def _box_volume(
    q: NDArray[np.float64], fx: NDArray[np.float64], fz: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Per-frame volume of the bounding box in the heading-aligned axes, shape (N, T).

    Extents along forward f = (fx, 0, fz), up, and side f x up = (-fz, 0, fx): for each axis
    max_j(p_j . a) - min_j(p_j . a) over the 16 joints.
    """
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    height = y.max(axis=0) - y.min(axis=0)
    if fx.size < _LOOP_FRAMES:
        # Small inputs: a few whole-array operations (numpy's per-call cost dominates).
        along = x * fx
        along += z * fz
        side = z * fx
        side -= x * fz
        box = along.max(axis=0) - along.min(axis=0)
        box *= height
        box *= side.max(axis=0) - side.min(axis=0)
        return np.asarray(box)
    # Large batches: running extremes joint by joint, so every operand stays in the cache
    # instead of streaming (16, N, T) temporaries through memory.
    proj = np.empty_like(fx)
    term = np.empty_like(fx)
    a_max = np.full_like(fx, -np.inf)
    a_min = np.full_like(fx, np.inf)
    s_max = np.full_like(fx, -np.inf)
    s_min = np.full_like(fx, np.inf)
    for j in range(x.shape[0]):
        np.multiply(x[j], fx, out=proj)
        proj += np.multiply(z[j], fz, out=term)
        np.maximum(a_max, proj, out=a_max)
        np.minimum(a_min, proj, out=a_min)
        np.multiply(z[j], fx, out=proj)
        proj -= np.multiply(x[j], fz, out=term)
        np.maximum(s_max, proj, out=s_max)
        np.minimum(s_min, proj, out=s_min)
    a_max -= a_min
    s_max -= s_min
    a_max *= height
    a_max *= s_max
    return a_max


def _features_from_components(q: NDArray[np.float64], fps: float) -> NDArray[np.float64]:
    """``features_from_frames`` on frames already in the (16, 3, N, T) layout; returns (N, 29)."""
    n_gaits, n_frames = q.shape[2:]
    out = np.empty((N_FEATURES, n_gaits))
    small = n_gaits * n_frames < _LOOP_FRAMES

    # 1. volume of the heading-aligned bounding box.
    fx, fz = heading_xz(q)
    out[0] = _over_time(_box_volume(q, fx, fz))

    # 2-4. the angles of the triangle (neck, left shoulder, right shoulder). With u = l_sh - neck,
    # w = r_sh - neck and e = l_sh - r_sh = u - w, the three corner cross products all have the
    # magnitude |u x w| (twice the area), so one cross product and three dot products suffice.
    neck = q[_J["neck"]]
    u = q[_J["left_shoulder"]] - neck
    w = q[_J["right_shoulder"]] - neck
    e = u - w
    twice_area = _cross_norm(u, w)
    corner_dots = np.stack((_dot(u, w), -_dot(w, e), _dot(u, e)))
    out[1:4] = np.degrees(_over_time(np.arctan2(twice_area, corner_dots)))

    # 5. trunk tilt from the vertical: the back is spine -> neck.
    back = neck - q[_J["spine"]]
    horizontal = np.sqrt(back[0] * back[0] + back[2] * back[2])
    out[4] = np.degrees(_over_time(np.arctan2(horizontal, back[1])))

    # 6. head against the back, at the neck (neck -> head and neck -> spine = -back).
    head = q[_J["head"]] - neck
    out[5] = np.degrees(_over_time(np.arctan2(_cross_norm(head, back), -_dot(head, back))))

    # 7-10. distances to the root.
    root = q[_J["root"]]
    if small:
        to_root = q[_DIST_JOINTS] - root
        out[6:10] = _over_time(np.sqrt(np.einsum("jc...,jc...->j...", to_root, to_root)))
    else:
        for k, joint in enumerate(_DIST_JOINTS):
            to_root = q[joint] - root
            out[6 + k] = _over_time(np.sqrt(np.einsum("c...,c...->...", to_root, to_root)))

    # 11-12. triangle areas.
    lhand = q[_J["left_hand"]]
    out[10] = 0.5 * _over_time(_cross_norm(q[_J["right_hand"]] - lhand, neck - lhand))
    lfoot = q[_J["left_foot"]]
    out[11] = 0.5 * _over_time(_cross_norm(q[_J["right_foot"]] - lfoot, root - lfoot))

    # 13-27. speed, acceleration and jerk magnitudes of hands, head and feet. The differences are
    # taken unscaled and each mean magnitude scaled once: mean|D^n p| fps^n = mean|D^n p fps^n|.
    # Large batches one joint at a time, so the working arrays stay in the CPU cache; small
    # inputs all five joints at once (fewer numpy calls). Both give the same numbers.
    groups = [_MOVING_JOINTS] if small else [np.array([j]) for j in _MOVING_JOINTS]
    for k, joints in enumerate(groups):
        rows = slice(12 + k, 12 + k + len(joints))
        diff = q[joints]
        for order in (1, 2, 3):
            target = slice(rows.start + 5 * (order - 1), rows.stop + 5 * (order - 1))
            if n_frames > order:
                diff = diff[..., 1:] - diff[..., :-1]
                magnitude = np.sqrt(np.einsum("jc...,jc...->j...", diff, diff))
                out[target] = _over_time(magnitude) * fps**order
            else:
                out[target] = 0.0

    # 28-29. stride length and gait-cycle time.
    stride, cycle, _ = stride_and_cycle_components(q, fps, (fx, fz))
    out[27] = stride
    out[28] = cycle
    return np.ascontiguousarray(out.T)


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
        size = batch_size if batch_size is not None else max(1, _BATCH_FRAMES // n_frames)
        for start in range(0, len(members), size):
            chunk = members[start : start + size]
            if len(chunk) == 1:
                out[chunk[0]] = features_from_frames(items[chunk[0]].frames, fps)
                continue
            # Straight into the computing layout: one strided copy per gait, no stacked copy.
            q = np.empty((N_JOINTS, 3, len(chunk), n_frames))
            for k, i in enumerate(chunk):
                q[:, :, k, :] = items[i].frames.transpose(1, 2, 0)
            out[chunk] = _features_from_components(q, fps)
    return out


def feature_dict(gait: Gait) -> dict[str, float]:
    """The 29 features of one gait as ``{name: value}``, in the order of ``FEATURE_NAMES``."""
    return dict(zip(FEATURE_NAMES, compute_features(gait).tolist(), strict=True))
