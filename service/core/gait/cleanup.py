"""Optional clean-up of imported walks, every step off by default (``CleanupOptions()``).

Three steps, applied in this order to canonical frames in metres:

1. ``drop_tpose``: drop leading calibration frames (a T-pose, or frames followed by a jump of the
   root, as in the retargeted CMU 07_04/07_08/07_12 clips whose frame 0 is a T-pose ~2 m away).
2. ``trim_straight``: keep the longest stretch of straight walking (the 100STYLE takes turn at
   the ends of the capture area).
3. ``smooth_window_s``: Savitzky-Golay smoothing of every joint coordinate before the features
   differentiate them (METHOD.md section 3 names noisy joints as the paper's limitation; this is
   an addition, off in ``paper`` mode).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from service.core.gait.gait import JOINT_INDEX, MIN_FRAMES, GaitValidationError

__all__ = [
    "CleanupError",
    "CleanupOptions",
    "apply_cleanup",
    "leading_calibration_frames",
    "smooth_frames",
    "straightest_stretch",
    "tpose_mask",
]


class CleanupError(GaitValidationError):
    """A clean-up step cannot be applied as asked; the message says why and what would work."""


@dataclass(frozen=True)
class CleanupOptions:
    """Which clean-up steps to apply, and their tolerances.

    Parameters
    ----------
    drop_tpose : bool
        Drop leading T-pose frames and frames before an early jump of the root.
    trim_straight : bool
        Keep only the longest straight walking stretch (``straightest_stretch``).
    smooth_window_s : float, optional
        Savitzky-Golay window in seconds (``smooth_frames``); ``None`` for no smoothing.
    heading_tolerance_deg : float
        Largest spread (max - min) of the walking heading within a straight stretch.
    min_straight_s : float
        Shortest acceptable straight stretch, in seconds.
    walking_speed_m_s : tuple of float
        Root speeds counted as walking.
    """

    drop_tpose: bool = False
    trim_straight: bool = False
    smooth_window_s: float | None = None
    heading_tolerance_deg: float = 30.0
    min_straight_s: float = 1.5
    walking_speed_m_s: tuple[float, float] = (0.2, 3.0)

    def __post_init__(self) -> None:
        if self.smooth_window_s is not None and not (
            np.isfinite(self.smooth_window_s) and self.smooth_window_s > 0
        ):
            raise CleanupError(
                f"smooth_window_s is {self.smooth_window_s!r}; expected a positive number of "
                "seconds or None"
            )
        if not 0 < self.heading_tolerance_deg <= 180:
            raise CleanupError(
                f"heading_tolerance_deg is {self.heading_tolerance_deg!r}; expected 0 < x <= 180"
            )
        if not self.min_straight_s > 0:
            raise CleanupError(f"min_straight_s is {self.min_straight_s!r}; expected > 0")
        low, high = self.walking_speed_m_s
        if not 0 <= low < high:
            raise CleanupError(
                f"walking_speed_m_s is {self.walking_speed_m_s!r}; "
                "expected (low, high) with 0 <= low < high"
            )

    @property
    def any(self) -> bool:
        return self.drop_tpose or self.trim_straight or self.smooth_window_s is not None


def tpose_mask(
    frames: NDArray[np.float64], *, max_elevation_deg: float = 30.0
) -> NDArray[np.bool_]:
    """Frames (T,) whose arms are held out straight and horizontal, as in a T-pose.

    Notes
    -----
    Per side, with ``a = hand - shoulder``: the arm is horizontal when its elevation
    ``asin(|a_y| / |a|)`` is below ``max_elevation_deg``, extended when ``|a|`` is at least 85 %
    of the upper arm plus forearm lengths, and out to the side when ``a / |a|`` points along the
    lateral axis (``left_shoulder - right_shoulder``, normalised) with cosine above 0.8 (left) or
    below -0.8 (right). A T-pose frame meets all three on both sides. Walking arms hang down, so
    their elevation is near 90 degrees.
    """
    j = JOINT_INDEX
    lateral = frames[:, j["left_shoulder"]] - frames[:, j["right_shoulder"]]
    lateral /= np.maximum(np.linalg.norm(lateral, axis=1, keepdims=True), 1e-12)
    ok = np.ones(frames.shape[0], dtype=bool)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        shoulder = frames[:, j[f"{side}_shoulder"]]
        elbow = frames[:, j[f"{side}_elbow"]]
        hand = frames[:, j[f"{side}_hand"]]
        arm = hand - shoulder
        length = np.maximum(np.linalg.norm(arm, axis=1), 1e-12)
        chain = np.linalg.norm(elbow - shoulder, axis=1) + np.linalg.norm(hand - elbow, axis=1)
        elevation = np.degrees(np.arcsin(np.clip(np.abs(arm[:, 1]) / length, 0.0, 1.0)))
        outward = sign * np.einsum("ti,ti->t", arm / length[:, None], lateral)
        ok &= (elevation < max_elevation_deg) & (length >= 0.85 * chain) & (outward > 0.8)
    return ok


def leading_calibration_frames(
    frames: NDArray[np.float64],
    fps: float,
    *,
    jump_m: float = 0.25,
    window_s: float = 0.5,
    hold_speed_m_s: float = 0.25,
) -> int:
    """How many leading frames are calibration: a T-pose hold, or frames before an early jump.

    Notes
    -----
    Let ``k`` be the length of the leading run of ``tpose_mask`` frames. The run is a
    calibration pose, and dropped, when it ends in a jump of the root (more than ``jump_m``
    metres between two consecutive frames, 10 m/s at 25 fps, beyond any walk), or when it is
    a single frame, or when the root holds still during it (mean horizontal speed below
    ``hold_speed_m_s``). Arms held out while walking on (the Bandai "musical" walk) are
    therefore kept. Then, if within the first ``window_s`` seconds after the dropped frames
    the root jumps, everything up to that jump is dropped too. The result always leaves at
    least ``MIN_FRAMES`` frames.
    """
    n_frames = frames.shape[0]
    root = frames[:, JOINT_INDEX["root"]]
    steps = np.linalg.norm(np.diff(root, axis=0), axis=1)
    mask = tpose_mask(frames)
    k = int(np.argmin(mask)) if not mask.all() else n_frames
    n = 0
    if k > 0:
        ends_in_jump = k < n_frames and steps[k - 1] > jump_m
        horizontal = np.linalg.norm(np.diff(root[:k, [0, 2]], axis=0), axis=1)
        holds_still = k == 1 or float(horizontal.mean()) * fps < hold_speed_m_s
        if ends_in_jump or holds_still:
            n = k
    window = max(1, round(window_s * fps))
    jumps = np.nonzero(steps[n : n + window] > jump_m)[0]
    if jumps.size:
        n += int(jumps[-1]) + 1
    return min(n, n_frames - MIN_FRAMES)


def straightest_stretch(
    frames: NDArray[np.float64],
    fps: float,
    *,
    heading_tolerance_deg: float = 30.0,
    min_straight_s: float = 1.5,
    walking_speed_m_s: tuple[float, float] = (0.2, 3.0),
    window_s: float = 2.0,
) -> tuple[int, int]:
    """The longest frame range ``[start, stop)`` of straight walking.

    Raises
    ------
    CleanupError
        If the longest straight stretch is shorter than ``min_straight_s``.

    Notes
    -----
    The root's horizontal travel over ``window_s`` seconds (2 s, more than one gait cycle of a
    slow walk), centred on frame t and shortened at the ends, gives a walking speed ``s_t`` and
    heading ``h_t = atan2(dz, dx)``; averaging over the window removes the sideways sway of
    single steps. A frame walks when ``low <= s_t <= high``. Within each run
    of walking frames the headings are unwrapped, and a two-pointer scan with monotone queues
    finds the longest window whose heading spread ``max h - min h`` is at most the tolerance,
    in O(T).
    """
    n = frames.shape[0]
    root = frames[:, JOINT_INDEX["root"]][:, [0, 2]]
    half = max(1, round(0.5 * window_s * fps))
    ahead = np.minimum(np.arange(n) + half, n - 1)
    behind = np.maximum(np.arange(n) - half, 0)
    travel = root[ahead] - root[behind]
    span_s = np.maximum(ahead - behind, 1) / fps
    speed = np.linalg.norm(travel, axis=1) / span_s
    low, high = walking_speed_m_s
    walking = (speed >= low) & (speed <= high)
    heading = np.degrees(np.arctan2(travel[:, 1], travel[:, 0]))
    best = (0, 0)
    t = 0
    while t < n:
        if not walking[t]:
            t += 1
            continue
        run_end = t
        while run_end < n and walking[run_end]:
            run_end += 1
        unwrapped = np.degrees(np.unwrap(np.radians(heading[t:run_end])))
        start, stop = _longest_within(unwrapped, heading_tolerance_deg)
        if stop - start > best[1] - best[0]:
            best = (t + start, t + stop)
        t = run_end
    length_s = (best[1] - best[0]) / fps
    if length_s < min_straight_s or best[1] - best[0] < MIN_FRAMES:
        raise CleanupError(
            f"the longest straight walking stretch is {length_s:.2f} s (heading within "
            f"{heading_tolerance_deg:g} degrees, root speed {low:g}-{high:g} m/s); expected at "
            f"least {min_straight_s:g} s; lower min_straight_s or turn trim_straight off"
        )
    return best


def _longest_within(values: NDArray[np.float64], spread: float) -> tuple[int, int]:
    """Longest ``[i, j)`` with ``max(values[i:j]) - min(values[i:j]) <= spread``."""
    highs: deque[int] = deque()
    lows: deque[int] = deque()
    best = (0, 0)
    left = 0
    for right, value in enumerate(values):
        while highs and values[highs[-1]] <= value:
            highs.pop()
        highs.append(right)
        while lows and values[lows[-1]] >= value:
            lows.pop()
        lows.append(right)
        while values[highs[0]] - values[lows[0]] > spread:
            left += 1
            if highs[0] < left:
                highs.popleft()
            if lows[0] < left:
                lows.popleft()
        if right + 1 - left > best[1] - best[0]:
            best = (left, right + 1)
    return best


def smooth_frames(
    frames: NDArray[np.float64], fps: float, window_s: float, *, polyorder: int = 3
) -> tuple[NDArray[np.float64], int]:
    """Savitzky-Golay smoothing along time; returns the frames and the window used, in frames.

    Notes
    -----
    ``scipy.signal.savgol_filter`` with a cubic (``polyorder``) fit over ``w`` frames, ``w`` the
    odd number nearest ``window_s * fps`` (at least ``polyorder + 2``, at most the clip's
    length, made odd), ``mode="interp"`` at the ends. A cubic fit keeps a constant velocity and
    acceleration exactly, so smoothing damps noise without biasing the speeds the features
    measure. A clip too short for any window (fewer than ``polyorder + 2`` frames) is returned
    unchanged with ``w = 1``.
    """
    n = frames.shape[0]
    window = round(window_s * fps)
    window = max(window, polyorder + 2)
    window = min(window, n)
    if window % 2 == 0:
        window -= 1
    if window < polyorder + 2:
        return frames, 1
    smoothed = savgol_filter(frames, window, polyorder, axis=0, mode="interp")
    return np.asarray(smoothed, dtype=np.float64), window


def apply_cleanup(
    frames: NDArray[np.float64], fps: float, options: CleanupOptions
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Apply the chosen steps in order; return the frames and a report for the gait metadata.

    The report has ``dropped_leading`` (frames), ``kept`` ([start, stop) in the input's frame
    numbers) and ``smooth_window_frames`` (or None), plus the options used.
    """
    start, stop = 0, frames.shape[0]
    report: dict[str, Any] = {
        "drop_tpose": options.drop_tpose,
        "trim_straight": options.trim_straight,
        "smooth_window_s": options.smooth_window_s,
        "dropped_leading": 0,
        "smooth_window_frames": None,
    }
    if options.drop_tpose:
        start = leading_calibration_frames(frames, fps)
        report["dropped_leading"] = start
    if options.trim_straight:
        a, b = straightest_stretch(
            frames[start:stop],
            fps,
            heading_tolerance_deg=options.heading_tolerance_deg,
            min_straight_s=options.min_straight_s,
            walking_speed_m_s=options.walking_speed_m_s,
        )
        start, stop = start + a, start + b
    report["kept"] = [int(start), int(stop)]
    out = frames[start:stop]
    if options.smooth_window_s is not None:
        out, window = smooth_frames(out, fps, options.smooth_window_s)
        report["smooth_window_frames"] = window
    return out, report
