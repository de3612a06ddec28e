"""Gaits: the 16-joint skeleton, importers, the 29 features and synthetic walkers."""

from service.core.gait.gait import (
    JOINT_INDEX,
    JOINT_NAMES,
    MAX_FPS,
    MAX_FRAMES,
    MIN_FPS,
    MIN_FRAMES,
    N_JOINTS,
    Gait,
    GaitValidationError,
    validate_frames,
)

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
