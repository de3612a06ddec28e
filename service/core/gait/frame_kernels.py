"""Compiled per-frame arithmetic of the gait features (METHOD.md section 3, features 1-27).

One pass over each frame computes what the vectorised numpy version needed some fifty whole-array
passes for: the heading-aligned bounding box, the four cross products and five dot products of
the angles and areas, the distances to the root, and the speed, acceleration and jerk magnitudes.
Every value is computed with exactly the floating-point operations, in exactly the order, of the
numpy expressions documented in ``service.core.gait.features`` (no fused multiply-add, no
reassociation: numba compiles without fast-math), so the features are the same bit for bit. The
means over frames, the arctangents and the foot strikes stay in numpy.

numba is imported on first use, so importing the gait package stays fast for commands that never
compute a feature.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from service.core.gait.gait import JOINT_INDEX

__all__ = ["N_VALUE_ROWS", "VALUE_ROWS", "frame_values"]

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
    """The loop that numba compiles; see ``frame_values``."""
    n_joints = q.shape[0]
    n_gaits = q.shape[2]
    n_frames = q.shape[3]
    neck, spine, head_j, root = _NECK, _SPINE, _HEAD, _ROOT
    lsh, rsh = _LEFT_SHOULDER, _RIGHT_SHOULDER
    lh, rh, lf, rf = _LEFT_HAND, _RIGHT_HAND, _LEFT_FOOT, _RIGHT_FOOT
    for n in range(n_gaits):
        for t in range(n_frames):
            # 1. volume: extents along forward (fx, 0, fz), up and side (-fz, 0, fx).
            f_x = fx[n, t]
            f_z = fz[n, t]
            x = q[0, 0, n, t]
            y = q[0, 1, n, t]
            z = q[0, 2, n, t]
            a_hi = a_lo = x * f_x + z * f_z
            s_hi = s_lo = z * f_x - x * f_z
            y_hi = y_lo = y
            for j in range(1, n_joints):
                x = q[j, 0, n, t]
                y = q[j, 1, n, t]
                z = q[j, 2, n, t]
                along = x * f_x + z * f_z
                side = z * f_x - x * f_z
                a_hi = max(a_hi, along)
                a_lo = min(a_lo, along)
                s_hi = max(s_hi, side)
                s_lo = min(s_lo, side)
                y_hi = max(y_hi, y)
                y_lo = min(y_lo, y)
            values[0, n, t] = ((a_hi - a_lo) * (y_hi - y_lo)) * (s_hi - s_lo)

            # Cross products |a x b| = sqrt((c_x^2 + c_y^2) + c_z^2) and dot products
            # (a_x b_x + a_y b_y) + a_z b_z, in that order.
            nx, ny, nz = q[neck, 0, n, t], q[neck, 1, n, t], q[neck, 2, n, t]
            ux, uy, uz = q[lsh, 0, n, t] - nx, q[lsh, 1, n, t] - ny, q[lsh, 2, n, t] - nz
            wx, wy, wz = q[rsh, 0, n, t] - nx, q[rsh, 1, n, t] - ny, q[rsh, 2, n, t] - nz
            cx = uy * wz - uz * wy
            cy = uz * wx - ux * wz
            cz = ux * wy - uy * wx
            values[1, n, t] = math.sqrt((cx * cx + cy * cy) + cz * cz)
            lhx, lhy, lhz = q[lh, 0, n, t], q[lh, 1, n, t], q[lh, 2, n, t]
            ax, ay, az = q[rh, 0, n, t] - lhx, q[rh, 1, n, t] - lhy, q[rh, 2, n, t] - lhz
            bx, by, bz = nx - lhx, ny - lhy, nz - lhz
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            values[2, n, t] = math.sqrt((cx * cx + cy * cy) + cz * cz)
            rx, ry, rz = q[root, 0, n, t], q[root, 1, n, t], q[root, 2, n, t]
            lfx, lfy, lfz = q[lf, 0, n, t], q[lf, 1, n, t], q[lf, 2, n, t]
            ax, ay, az = q[rf, 0, n, t] - lfx, q[rf, 1, n, t] - lfy, q[rf, 2, n, t] - lfz
            bx, by, bz = rx - lfx, ry - lfy, rz - lfz
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            values[3, n, t] = math.sqrt((cx * cx + cy * cy) + cz * cz)
            hx, hy, hz = q[head_j, 0, n, t] - nx, q[head_j, 1, n, t] - ny, q[head_j, 2, n, t] - nz
            kx, ky, kz = nx - q[spine, 0, n, t], ny - q[spine, 1, n, t], nz - q[spine, 2, n, t]
            cx = hy * kz - hz * ky
            cy = hz * kx - hx * kz
            cz = hx * ky - hy * kx
            values[4, n, t] = math.sqrt((cx * cx + cy * cy) + cz * cz)
            values[5, n, t] = math.sqrt(kx * kx + kz * kz)
            ex, ey, ez = ux - wx, uy - wy, uz - wz
            values[6, n, t] = (ux * wx + uy * wy) + uz * wz
            values[7, n, t] = -((wx * ex + wy * ey) + wz * ez)
            values[8, n, t] = (ux * ex + uy * ey) + uz * ez
            values[9, n, t] = -((hx * kx + hy * ky) + hz * kz)
            values[10, n, t] = ky
            for k, joint in enumerate((rh, lh, rf, lf)):
                dx = q[joint, 0, n, t] - rx
                dy = q[joint, 1, n, t] - ry
                dz = q[joint, 2, n, t] - rz
                values[11 + k, n, t] = math.sqrt((dx * dx + dy * dy) + dz * dz)

        # 13-27: |D p|, |D^2 p|, |D^3 p| of the moving joints, the differences taken exactly as
        # successive np.diff calls take them (D^2 p[t] = D p[t+1] - D p[t]).
        for k in range(len(_MOVING)):
            joint = _MOVING[k]
            for t in range(n_frames - 1):
                s1 = 0.0
                s2 = 0.0
                s3 = 0.0
                for c in range(3):
                    p0 = q[joint, c, n, t]
                    p1 = q[joint, c, n, t + 1]
                    d1 = p1 - p0
                    s1 = s1 + d1 * d1
                    if t + 2 < n_frames:
                        p2 = q[joint, c, n, t + 2]
                        d2 = (p2 - p1) - d1
                        s2 = s2 + d2 * d2
                        if t + 3 < n_frames:
                            p3 = q[joint, c, n, t + 3]
                            d3 = ((p3 - p2) - (p2 - p1)) - d2
                            s3 = s3 + d3 * d3
                speed[k, n, t] = math.sqrt(s1)
                if t + 2 < n_frames:
                    accel[k, n, t] = math.sqrt(s2)
                    if t + 3 < n_frames:
                        jerk[k, n, t] = math.sqrt(s3)


_compiled: Callable[..., None] | None = None


def frame_values(
    q: NDArray[np.float64], fx: NDArray[np.float64], fz: NDArray[np.float64]
) -> tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]
]:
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
    global _compiled
    if _compiled is None:
        import numba

        try:
            # Cached next to this file (or in the user's cache) so later processes load it.
            _compiled = numba.njit(cache=True, nogil=True)(_frame_values_py)
        except RuntimeError:  # no writable cache location: compile in every process instead
            _compiled = numba.njit(nogil=True)(_frame_values_py)
    n_gaits, n_frames = q.shape[2:]
    values = np.empty((N_VALUE_ROWS, n_gaits, n_frames))
    moving = len(_MOVING)
    speed = np.empty((moving, n_gaits, max(n_frames - 1, 0)))
    accel = np.empty((moving, n_gaits, max(n_frames - 2, 0)))
    jerk = np.empty((moving, n_gaits, max(n_frames - 3, 0)))
    kernel: Any = _compiled
    kernel(
        np.ascontiguousarray(q),
        np.ascontiguousarray(fx),
        np.ascontiguousarray(fz),
        values,
        speed,
        accel,
        jerk,
    )
    return values, speed, accel, jerk
