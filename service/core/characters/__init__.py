"""The paper's Algorithm 1: choosing labelled gaits of a level and animating characters."""

from service.core.characters.animation import GaitBank, frame_index, pose_at, poses_at
from service.core.characters.choosing import (
    LEVELS5,
    CandidateGait,
    NoQualifyingGaitError,
    Requirement,
    choose_character_gait,
    choose_character_gaits,
    walking_speed,
)

__all__ = [
    "LEVELS5",
    "CandidateGait",
    "GaitBank",
    "NoQualifyingGaitError",
    "Requirement",
    "choose_character_gait",
    "choose_character_gaits",
    "frame_index",
    "pose_at",
    "poses_at",
    "walking_speed",
]
