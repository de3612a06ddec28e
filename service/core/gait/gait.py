"""The gait value: T poses of the paper's 16 joints at a capture rate.

METHOD.md section 1: canonical units are metres, y up, right-handed, and the joints come in the
order of ``JOINT_NAMES``.
"""

from __future__ import annotations

import math
from dataclasses import InitVar, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "JOINT_INDEX",
    "JOINT_NAMES",
    "MAX_FPS",
    "MAX_FRAMES",
    "MIN_FPS",
    "MIN_FRAMES",
    "N_JOINTS",
    "Gait",
    "GaitValidationError",
    "validate_frames",
]

JOINT_NAMES: tuple[str, ...] = (
    "root",
    "spine",
    "neck",
    "head",
    "left_shoulder",
    "left_elbow",
    "left_hand",
    "right_shoulder",
    "right_elbow",
    "right_hand",
    "left_hip",
    "left_knee",
    "left_foot",
    "right_hip",
    "right_knee",
    "right_foot",
)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}
N_JOINTS = len(JOINT_NAMES)

MIN_FRAMES = 2
# 10 minutes at 120 fps; a perception stimulus or a /classify body is far shorter.
MAX_FRAMES = 72_000
MIN_FPS = 1.0
MAX_FPS = 1000.0


class GaitValidationError(ValueError):
    """A gait's frames or frame rate are not acceptable; the message says what and why."""


def validate_frames(
    frames: Any, fps: Any, *, known_finite: bool = False
) -> tuple[NDArray[np.float64], float]:
    """Check and convert frames and fps in one vectorised pass.

    Parameters
    ----------
    frames : array_like, shape (T, 16, 3)
        Joint positions in metres, y up, in the order of ``JOINT_NAMES``.
    fps : float
        Capture rate in frames per second.
    known_finite : bool
        The caller has already checked that every value is finite (a reader that converted
        the values in a compiled pass, ``frame_kernels.finite_float64``): that check, a pass
        over the whole array, is skipped. Everything else is still checked.

    Returns
    -------
    frames : ndarray of float64, shape (T, 16, 3), C-contiguous and read-only
    fps : float

    Raises
    ------
    GaitValidationError
        With a message naming what was received and what is allowed.
    """
    if isinstance(fps, bool) or not isinstance(fps, int | float | np.integer | np.floating):
        raise GaitValidationError(f"fps is {fps!r} ({type(fps).__name__}); expected a number")
    fps_value = float(fps)
    # math, not numpy: a ufunc call on one Python float costs four times as much (every
    # Gait, so every /classify request, passes here).
    if not math.isfinite(fps_value) or not MIN_FPS <= fps_value <= MAX_FPS:
        raise GaitValidationError(
            f"fps is {fps_value!r}; expected a finite number between {MIN_FPS:g} and {MAX_FPS:g}"
        )
    try:
        array = np.asarray(frames, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GaitValidationError(
            f"joints could not be read as an array of numbers ({exc}); "
            "expected (frames, 16, 3) numbers"
        ) from exc
    if array.ndim != 3 or array.shape[1:] != (N_JOINTS, 3):
        raise GaitValidationError(
            f"joints has shape {array.shape}; expected (frames, {N_JOINTS}, 3)"
        )
    n_frames = array.shape[0]
    if n_frames < MIN_FRAMES:
        raise GaitValidationError(
            f"joints has {n_frames} frame(s); expected at least {MIN_FRAMES}"
        )
    if n_frames > MAX_FRAMES:
        raise GaitValidationError(
            f"joints has {n_frames} frames; expected at most {MAX_FRAMES}"
        )
    if not known_finite:
        finite = np.isfinite(array)
        if not finite.all():
            t, j, c = np.argwhere(~finite)[0]
            raise GaitValidationError(
                f"joints contains a non-finite value ({array[t, j, c]!r}) at frame {t}, "
                f"joint {JOINT_NAMES[j]}, axis {'xyz'[c]}; expected finite numbers"
            )
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array, fps_value


@dataclass(frozen=True, eq=False)
class Gait:
    """A walk: ``frames`` (T x 16 x 3, float64, metres, y up), ``fps`` and where it came from.

    Constructing one validates it (see ``validate_frames``); the frames are stored read-only so a
    gait can be shared between threads and caches without copies. ``known_finite=True`` is for
    a reader that has already checked every value is finite (``validate_frames``).
    """

    frames: NDArray[np.float64]
    fps: float
    source: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    known_finite: InitVar[bool] = False

    def __post_init__(self, known_finite: bool) -> None:
        frames, fps = validate_frames(self.frames, self.fps, known_finite=known_finite)
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "fps", fps)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps

    def joint(self, name: str) -> NDArray[np.float64]:
        """The (T, 3) trajectory of one canonical joint."""
        return self.frames[:, JOINT_INDEX[name]]
