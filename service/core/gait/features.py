"""The paper's 29 gait features (METHOD.md section 3; paper, section 4 and Table 2).

``compute_features(gait)`` gives the vector F in the order of ``FEATURE_NAMES``;
``compute_features_many(gaits)`` computes many at once, batching gaits of equal length and frame
rate. Per batch: the frames rearranged joint- and component-major (``to_components``), the
per-frame arithmetic of features 1-27 in one compiled pass (``frame_kernels.frame_values``), then
whole-array numpy for the arctangents, the means over frames and the foot strikes (28-29), so
numpy's per-call overhead is paid per batch, not per gait. Batched and one-by-one results are
equal bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from service.core.gait.footstrikes import (
    fill_components,
    heading_xz,
    stride_and_cycle_components,
    to_components,
)
from service.core.gait.frame_kernels import VALUE_ROWS as _ROW
from service.core.gait.frame_kernels import frame_values
from service.core.gait.gait import N_JOINTS, Gait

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

# Gaits are stacked into batches of about this many frames: big enough to amortise numpy's
# per-call overhead, small enough for the working arrays to stay in the CPU cache.
_BATCH_FRAMES = 4800


def _over_time(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean over the last (time) axis: what ``a.mean(axis=-1)`` computes, bit for bit (the same
    pairwise sum divided by the count), without ``mean``'s per-call Python overhead, which adds
    up over the means of a batch."""
    return np.asarray(np.add.reduce(a, axis=-1) / a.shape[-1])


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
    speed per step |p[t+1] - p[t]| fps, (left, right), into ``step_speed`` (2, N, T - 1).

    The per-frame arithmetic is one compiled pass (``frame_kernels.frame_values``); the means,
    arctangents and unit conversions are whole-array numpy calls.
    """
    n_gaits, n_frames = q.shape[2:]
    fx, fz = heading_xz(q)
    values, speed, accel, jerk = frame_values(q, fx, fz)

    # 1, 7-10: volume and distances; 11-12: triangle areas |(b - a) x (c - a)| / 2.
    out[0] = _over_time(values[_ROW["volume"]])
    out[6:10] = _over_time(values[_ROW["dist_rhand"] : _ROW["dist_lfoot"] + 1])
    out[10:12] = 0.5 * _over_time(values[_ROW["area_hands_neck"] : _ROW["area_feet_root"] + 1])

    # 2-6. angles atan2(|a x b|, a . b): the shoulder triangle's three corners share |u x w|;
    # head against the back atan2(|head x back|, -(head . back)); the trunk's tilt from the
    # vertical atan2(|back_xz|, back_y).
    angles = np.empty((5, n_gaits, n_frames))
    np.arctan2(
        values[_ROW["sin_shoulders"]],
        values[_ROW["cos_neck"] : _ROW["cos_lshoulder"] + 1],
        out=angles[:3],
    )
    np.arctan2(
        values[_ROW["sin_head_back"] : _ROW["back_horizontal"] + 1],
        values[_ROW["cos_head_back"] : _ROW["back_vertical"] + 1],
        out=angles[3:],
    )
    mean_angles = np.degrees(_over_time(angles))
    out[1:4] = mean_angles[:3]
    out[5] = mean_angles[3]
    out[4] = mean_angles[4]

    # 13-27. mean magnitudes of the unscaled differences, scaled once:
    # mean|D^n p| fps^n = mean|D^n p fps^n|. A clip too short for an order observed no change.
    for order, magnitude in enumerate((speed, accel, jerk), start=1):
        rows = slice(12 + 5 * (order - 1), 17 + 5 * (order - 1))
        out[rows] = _over_time(magnitude) * fps**order if n_frames > order else 0.0
    # The feet's speed per step (rows 4 and 3 of ``speed``: left foot, right foot) serves the
    # foot strikes rather than being computed again.
    np.multiply(speed[4:2:-1], fps, out=step_speed)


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
            # Straight into the computing layout, gait by gait: no stacked copy.
            q = np.empty((N_JOINTS, 3, len(chunk), n_frames))
            for k, i in enumerate(chunk):
                fill_components(q, k, items[i].frames)
            out[chunk] = _features_from_components(q, fps)
    return out


def feature_dict(gait: Gait) -> dict[str, float]:
    """The 29 features of one gait as ``{name: value}``, in the order of ``FEATURE_NAMES``."""
    return dict(zip(FEATURE_NAMES, compute_features(gait).tolist(), strict=True))
