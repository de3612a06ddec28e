"""The shortest gait the classifier accepts: one rule for /classify (JSON, batch, multipart)
and ``demeanor classify``.

A gait must have at least ``frames`` frames and last at least ``seconds``, so that every one of
the 29 features is measured rather than filled in:

- ``frames = 4``: jerk is the third forward difference of positions (METHOD.md section 3), so
  it needs four frames; with two or three, accelerations and jerks would be averages over no
  frame at all.
- ``seconds = 2 * LOCAL_MIN_S = 0.5``: a foot strike is the lowest point of the foot within
  +-``LOCAL_MIN_S`` (``service.core.gait.footstrikes``); a shorter clip cannot hold one such
  window, and its stride length and cycle time would rest on the speed-based guess alone.

The duration is ``n_frames / fps`` (what a player shows), so the frame count needed is
``max(4, ceil(0.5 * fps))``: 15 frames at 30 fps, 60 at 120 fps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from service.core.gait.footstrikes import LOCAL_MIN_S
from service.errors import Unprocessable

__all__ = ["CLASSIFY_MINIMUM", "GaitMinimum"]


@dataclass(frozen=True)
class GaitMinimum:
    """At least ``frames`` frames and ``seconds`` of capture."""

    frames: int
    seconds: float

    def frames_at(self, fps: float) -> int:
        """The fewest frames that meet both parts of the rule at ``fps``."""
        # The epsilon keeps 0.5 s x 30 fps at 15 frames despite binary rounding.
        return max(self.frames, math.ceil(self.seconds * fps - 1e-9))

    def describe(self) -> str:
        return f"at least {self.frames} frames and {self.seconds:g} s"

    def check(self, n_frames: int, fps: float, *, what: str = "the gait") -> None:
        """Raise ``Unprocessable`` (422) naming the frame count and the minimum when too short."""
        needed = self.frames_at(fps)
        if n_frames >= needed:
            return
        raise Unprocessable(
            f"{what} has {n_frames} frame(s) at {fps:g} fps ({n_frames / fps:.3g} s); "
            f"classifying needs at least {needed} frames at {fps:g} fps ({self.describe()}: "
            f"jerk needs {self.frames} frames, a foot strike a {self.seconds:g} s window)"
        )


CLASSIFY_MINIMUM = GaitMinimum(frames=4, seconds=2 * LOCAL_MIN_S)
