"""Gaits: the 16-joint skeleton, importers, the 29 features and synthetic walkers."""

from service.core.gait.arrays import gait_from_json_obj, read_joint_array, write_joint_array
from service.core.gait.bvh import BvhMotion, BvhParseError, parse_bvh, read_bvh
from service.core.gait.cleanup import CleanupError, CleanupOptions
from service.core.gait.features import (
    FEATURE_NAMES,
    FEATURE_VERSION,
    N_FEATURES,
    compute_features,
    compute_features_many,
    feature_dict,
)
from service.core.gait.footstrikes import (
    GaitCycleEstimate,
    detect_foot_strikes,
    estimate_gait_cycle,
)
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
from service.core.gait.loading import (
    GAIT_SUFFIXES,
    UnsupportedGaitFile,
    expand_gait_paths,
    gait_from_bvh,
    load_gait,
)
from service.core.gait.skeleton import SKELETON_PRESETS, SkeletonMappingError, auto_joint_map
from service.core.gait.synth import WalkerParams, random_walker_params, synthesize_walk
from service.core.gait.units import UnitsError

__all__ = [
    "FEATURE_NAMES",
    "FEATURE_VERSION",
    "GAIT_SUFFIXES",
    "JOINT_INDEX",
    "JOINT_NAMES",
    "MAX_FPS",
    "MAX_FRAMES",
    "MIN_FPS",
    "MIN_FRAMES",
    "N_FEATURES",
    "N_JOINTS",
    "SKELETON_PRESETS",
    "BvhMotion",
    "BvhParseError",
    "CleanupError",
    "CleanupOptions",
    "Gait",
    "GaitCycleEstimate",
    "GaitValidationError",
    "SkeletonMappingError",
    "UnitsError",
    "UnsupportedGaitFile",
    "WalkerParams",
    "auto_joint_map",
    "compute_features",
    "compute_features_many",
    "detect_foot_strikes",
    "estimate_gait_cycle",
    "expand_gait_paths",
    "feature_dict",
    "gait_from_bvh",
    "gait_from_json_obj",
    "load_gait",
    "parse_bvh",
    "random_walker_params",
    "read_bvh",
    "read_joint_array",
    "synthesize_walk",
    "validate_frames",
    "write_joint_array",
]
