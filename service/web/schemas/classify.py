"""OpenAPI documentation of /classify: the request body (parsed by hand) and the answers."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from service.core.classifier.extrapolation import EXTRAPOLATION_LIMIT
from service.core.gait import JOINT_NAMES, MAX_FPS, MIN_FPS, N_JOINTS
from service.modeling.gait_minimum import CLASSIFY_MINIMUM
from service.modeling.gait_payload import MAX_BATCH, UNIT_FACTORS
from service.modeling.npy_payload import NPY_CONTENT_TYPE

__all__ = [
    "CLASSIFY_QUERY_PARAMETERS",
    "CLASSIFY_REQUEST_BODY",
    "ClassifyAnswer",
    "ClassifyBatchAnswer",
    "EchoSizeAnswer",
    "ModelInfo",
]


class ModelInfo(BaseModel):
    id: int = Field(description="The model version that answered")
    trained_at: str = Field(description="ISO 8601, UTC")
    accuracy3: float | None = Field(
        description="Mean accuracy of the three-level classifier, repeated 10-fold CV"
    )
    accuracy5: float | None = Field(
        description="Mean accuracy of the five-level classifier, repeated 10-fold CV"
    )
    feature_version: str


class Probabilities(BaseModel):
    HS: float
    S: float
    N: float
    D: float
    HD: float


class ClassifyAnswer(BaseModel):
    level: str = Field(description="HS, S, N, D or HD (five-level SVM)")
    level3: str = Field(description="S, N or D (three-level SVM)")
    probabilities: Probabilities = Field(description="Per level, summing to 1")
    score: float = Field(description="Continuous dominance estimate r in [-1, 1]")
    model: ModelInfo
    warnings: list[str] = Field(
        default_factory=list,
        description="Features far outside the training range (scaled beyond "
        f"+-{EXTRAPOLATION_LIMIT:g} where the range scales to [-1, 1]), farthest first; the "
        "answer is still given but rests less on the training data. Empty for a gait like the "
        "training gaits.",
    )
    id: str | None = Field(default=None, description="The gait's id, when the batch gave one")
    file: str | None = Field(default=None, description="The uploaded file's name (multipart)")


class ClassifyBatchAnswer(BaseModel):
    results: list[ClassifyAnswer]
    model: ModelInfo


class EchoSizeAnswer(BaseModel):
    bytes: int


_POINT: dict[str, Any] = {
    "type": "array",
    "items": {"type": "number"},
    "minItems": 3,
    "maxItems": 3,
    "description": "[x, y, z] in the given units (metres by default), y up",
}
_GAIT: dict[str, Any] = {
    "type": "object",
    "required": ["fps", "joints"],
    "additionalProperties": False,
    "properties": {
        "fps": {
            "type": "number",
            "minimum": MIN_FPS,
            "maximum": MAX_FPS,
            "description": "Capture rate, frames per second",
        },
        "joints": {
            "type": "array",
            "minItems": CLASSIFY_MINIMUM.frames,
            "description": f"Frames x {N_JOINTS} joints x [x, y, z], joints in this order: "
            + ", ".join(JOINT_NAMES)
            + f"; {CLASSIFY_MINIMUM.describe()} (max({CLASSIFY_MINIMUM.frames}, "
            f"ceil({CLASSIFY_MINIMUM.seconds:g} x fps)) frames), else 422",
            "items": {
                "type": "array",
                "minItems": N_JOINTS,
                "maxItems": N_JOINTS,
                "items": _POINT,
            },
        },
        "joint_names": {
            "type": "array",
            "items": {"type": "string", "enum": list(JOINT_NAMES)},
            "minItems": N_JOINTS,
            "maxItems": N_JOINTS,
            "uniqueItems": True,
            "description": "The joint of each column, when the order differs from the canonical",
        },
        "units": {
            "oneOf": [
                {"type": "string", "enum": sorted(UNIT_FACTORS)},
                {"type": "number", "exclusiveMinimum": 0, "description": "metres per unit"},
            ],
            "description": "Units of the coordinates (default metres)",
        },
        "id": {"type": "string", "description": "Echoed back in a batch answer"},
        "source": {"type": "string", "description": "Free text, ignored"},
    },
}
_BATCH: dict[str, Any] = {
    "type": "object",
    "required": ["gaits"],
    "additionalProperties": False,
    "properties": {
        "gaits": {"type": "array", "items": _GAIT, "minItems": 1, "maxItems": MAX_BATCH}
    },
}

CLASSIFY_REQUEST_BODY: dict[str, Any] = {
    "required": True,
    "content": {
        "application/json": {"schema": {"oneOf": [_GAIT, _BATCH]}},
        NPY_CONTENT_TYPE: {
            "schema": {
                "type": "string",
                "format": "binary",
                "description": f"One .npy file (numpy.save, format 1.0-3.0) of a (frames, "
                f"{N_JOINTS}, 3) float64 or float32 array (little- or big-endian, C or Fortran "
                "order; never a pickle), joints in this order: "
                + ", ".join(JOINT_NAMES)
                + f"; {CLASSIFY_MINIMUM.describe()}. The capture rate is the query parameter "
                "`fps` (required), the units the optional `units`. Answers exactly what the "
                "same gait sent as JSON answers; a malformed header, dtype, shape or length, "
                "a non-finite value, a missing or out-of-range fps or too few frames is a 422 "
                "naming it.",
            }
        },
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["file"],
                "properties": {
                    "file": {
                        "type": "array",
                        "items": {"type": "string", "format": "binary"},
                        "description": "One or more motion files: .bvh, .npy, .json, .csv",
                    },
                    "skeleton": {"type": "string", "default": "auto"},
                    "units": {"type": "string", "default": "auto"},
                },
            }
        },
    },
}

# Query parameters of /classify: they carry what a binary (.npy) body cannot.
CLASSIFY_QUERY_PARAMETERS: list[dict[str, Any]] = [
    {
        "name": "fps",
        "in": "query",
        "required": False,
        "schema": {"type": "number", "minimum": MIN_FPS, "maximum": MAX_FPS},
        "description": f"Capture rate in frames per second; required with an {NPY_CONTENT_TYPE} "
        "body (a JSON body carries its own `fps`)",
    },
    {
        "name": "units",
        "in": "query",
        "required": False,
        "schema": {
            "oneOf": [
                {"type": "string", "enum": sorted(UNIT_FACTORS)},
                {"type": "number", "exclusiveMinimum": 0, "description": "metres per unit"},
            ]
        },
        "description": f"Units of the coordinates of an {NPY_CONTENT_TYPE} body (default metres)",
    },
]
