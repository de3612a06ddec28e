"""The paper's 29 gait features (METHOD.md section 3; paper, section 4 and Table 2).

``compute_features(gait)`` gives the vector F in the order of ``FEATURE_NAMES``;
``compute_features_many(gaits)`` computes many at once, batching gaits of equal length and frame
rate. Every feature of a batch, one gait or many, is one call of a compiled kernel
(``frame_kernels.gait_features``: the per-frame arithmetic, the arctangents, numpy's pairwise
means over frames and the foot strikes of features 28-29), so a single gait costs no numpy
call per feature. Each gait is computed on its own, so batched and one-by-one results are equal
bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from service.core.gait.footstrikes import finish_speed_rule, rule_parameters
from service.core.gait.frame_kernels import gait_features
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

# Gaits are stacked into batches of about this many frames: the kernel's working arrays stay
# in the CPU cache.
_BATCH_FRAMES = 4800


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
    out = _features_of_batch(frames[None] if single else frames, fps)
    return out[0].copy() if single else out


def _features_of_batch(frames: NDArray[np.float64], fps: float) -> NDArray[np.float64]:
    """``features_from_frames`` of (N, T, 16, 3) frames; returns (N, 29)."""
    out, method, speed_inputs = gait_features(frames, fps, rule_parameters(fps, frames.shape[1]))
    if speed_inputs is not None:
        # Gaits whose stride falls back to Alexander's relation get it from numpy (in place).
        finish_speed_rule(out[:, 27], out[:, 28], method, speed_inputs)
    return out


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
    if len(items) == 1:  # the common case of a request: no grouping
        return _features_of_batch(items[0].frames[None], items[0].fps)
    out = np.empty((len(items), N_FEATURES))
    groups: dict[tuple[int, float], list[int]] = {}
    for i, gait in enumerate(items):
        groups.setdefault((gait.n_frames, gait.fps), []).append(i)
    for (n_frames, fps), members in groups.items():
        size = batch_size if batch_size is not None else max(1, _BATCH_FRAMES // n_frames)
        for start in range(0, len(members), size):
            chunk = members[start : start + size]
            if len(chunk) == 1:  # a view of the gait's frames, no copy
                frames = items[chunk[0]].frames[None]
            else:
                frames = np.empty((len(chunk), n_frames, N_JOINTS, 3))
                for k, i in enumerate(chunk):
                    frames[k] = items[i].frames
            out[chunk] = _features_of_batch(frames, fps)
    return out


def feature_dict(gait: Gait) -> dict[str, float]:
    """The 29 features of one gait as ``{name: value}``, in the order of ``FEATURE_NAMES``."""
    return dict(zip(FEATURE_NAMES, compute_features(gait).tolist(), strict=True))
