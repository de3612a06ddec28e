"""Serving a stimulus' joint positions to the player."""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from service.core.gait.gait import JOINT_NAMES
from service.db.models.study import StudyStatus
from service.db.repositories.study import frames_from_bytes, get_stimulus
from service.errors import NotFound

__all__ = ["stimulus_payload"]

JOINT_DECIMALS = 4
_SERVED_STATUSES = (StudyStatus.OPEN.value, StudyStatus.PAUSED.value)


def stimulus_payload(session: Session, stimulus_id: int) -> dict[str, Any]:
    """``{"id", "fps", "n_frames", "joint_names", "joints"}`` for a stimulus of a running study.

    Stimuli of open or paused studies are public (they are what every participant is shown and
    carry no participant data; keeping them token-free lets browsers and proxies cache them).
    Positions are rounded to ``JOINT_DECIMALS`` decimals of a metre.
    Those of draft and closed studies answer 404. The gait id and dataset are left out so
    participants stay blind to them.
    """
    stimulus, study = get_stimulus(session, stimulus_id)
    if study.status not in _SERVED_STATUSES:
        raise NotFound(f"no stimulus with id {stimulus_id} in a running study")
    # 0.1 mm is far below what a player can show and halves the payload against full float64.
    frames = np.round(frames_from_bytes(stimulus.frames), JOINT_DECIMALS)
    return {
        "id": stimulus.id,
        "fps": stimulus.fps,
        "n_frames": stimulus.n_frames,
        "joint_names": list(JOINT_NAMES),
        "joints": frames,
    }
