"""Fitted models as bytes with a metadata header, refused when they would not load faithfully.

Layout: the 8-byte magic ``DMNRMDL1``, a 4-byte big-endian header length, the header as UTF-8
JSON, then the pickle. The header is readable without unpickling anything, so a server can
check it (feature version, scikit-learn version, payload digest) before trusting the payload.
Pickles run code when loaded: feed ``from_bytes`` only bytes this application wrote itself
(its own database), never an upload.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import platform
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sklearn

__all__ = [
    "FORMAT_VERSION",
    "MAGIC",
    "LoadedModel",
    "ModelFormatError",
    "ModelHeader",
    "from_bytes",
    "read_header",
    "to_bytes",
]

MAGIC = b"DMNRMDL1"
FORMAT_VERSION = 1
_LENGTH = struct.Struct(">I")


class ModelFormatError(ValueError):
    """The bytes are not a model this process can load faithfully; the message says why."""


@dataclass(frozen=True)
class ModelHeader:
    """What a serialised model was trained on and with."""

    feature_names: tuple[str, ...]
    feature_version: str
    sklearn_version: str
    numpy_version: str
    python_version: str
    estimator: str
    payload_sha256: str
    format_version: int = FORMAT_VERSION
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "format_version": self.format_version,
            "feature_names": list(self.feature_names),
            "feature_version": self.feature_version,
            "sklearn_version": self.sklearn_version,
            "numpy_version": self.numpy_version,
            "python_version": self.python_version,
            "estimator": self.estimator,
            "payload_sha256": self.payload_sha256,
            "metadata": dict(self.metadata),
        }


@dataclass(frozen=True)
class LoadedModel:
    """A model read back by ``from_bytes``, with its header."""

    model: Any
    header: ModelHeader


def _describe(model: object) -> str:
    if isinstance(model, Mapping):
        inner = ", ".join(f"{key}: {_describe(value)}" for key, value in model.items())
        return "{" + inner + "}"
    cls = type(model)
    return f"{cls.__module__}.{cls.__qualname__}"


def to_bytes(
    model: object,
    *,
    feature_names: Sequence[str],
    feature_version: str,
    metadata: Mapping[str, Any] | None = None,
) -> bytes:
    """Serialise a fitted estimator (or a mapping of them, e.g. five- and three-level models).

    Parameters
    ----------
    model : object
        Anything picklable; typically a fitted ``DominanceClassifier``.
    feature_names : sequence of str
        The feature vector's names in order (the model's columns).
    feature_version : str
        The feature code's version; ``from_bytes`` can refuse a model of another version.
    metadata : mapping, optional
        JSON-serialisable extras stored in the header (e.g. accuracies).

    Returns
    -------
    bytes
    """
    names = tuple(str(name) for name in feature_names)
    n_features = getattr(model, "n_features_in_", None)
    if n_features is not None and int(n_features) != len(names):
        raise ValueError(
            f"the model was fitted on {n_features} features but {len(names)} feature names "
            "were given; expected one name per column"
        )
    payload = pickle.dumps(model, protocol=5)
    header = ModelHeader(
        feature_names=names,
        feature_version=str(feature_version),
        sklearn_version=sklearn.__version__,
        numpy_version=np.__version__,
        python_version=platform.python_version(),
        estimator=_describe(model),
        payload_sha256=hashlib.sha256(payload).hexdigest(),
        metadata=dict(metadata or {}),
    )
    header_bytes = json.dumps(header.to_json(), sort_keys=True).encode("utf-8")
    return MAGIC + _LENGTH.pack(len(header_bytes)) + header_bytes + payload


def _split(data: bytes | bytearray | memoryview) -> tuple[ModelHeader, bytes]:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ModelFormatError(f"expected bytes, got {type(data).__name__}")
    raw = bytes(data)
    if not raw.startswith(MAGIC):
        raise ModelFormatError(
            f"the bytes start with {raw[:8]!r}, not {MAGIC!r}: not a serialised Demeanor model"
        )
    start = len(MAGIC) + _LENGTH.size
    if len(raw) < start:
        raise ModelFormatError(f"the model is truncated: {len(raw)} bytes, no header length")
    (length,) = _LENGTH.unpack(raw[len(MAGIC) : start])
    if len(raw) < start + length:
        raise ModelFormatError(
            f"the model is truncated: its header claims {length} bytes, {len(raw) - start} follow"
        )
    try:
        fields = json.loads(raw[start : start + length].decode("utf-8"))
        header = ModelHeader(
            feature_names=tuple(fields["feature_names"]),
            feature_version=fields["feature_version"],
            sklearn_version=fields["sklearn_version"],
            numpy_version=fields["numpy_version"],
            python_version=fields["python_version"],
            estimator=fields["estimator"],
            payload_sha256=fields["payload_sha256"],
            format_version=int(fields["format_version"]),
            metadata=fields.get("metadata", {}),
        )
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ModelFormatError(f"the model header is unreadable ({exc})") from exc
    if header.format_version != FORMAT_VERSION:
        raise ModelFormatError(
            f"the model has format version {header.format_version}; "
            f"this code reads version {FORMAT_VERSION}"
        )
    return header, raw[start + length :]


def read_header(data: bytes | bytearray | memoryview) -> ModelHeader:
    """The header alone, without unpickling the payload."""
    return _split(data)[0]


def _minor(version: str) -> tuple[str, ...]:
    return tuple(version.split(".")[:2])


def from_bytes(
    data: bytes | bytearray | memoryview, *, expected_feature_version: str | None = None
) -> LoadedModel:
    """Load a model written by ``to_bytes`` after checking that it will behave as it did.

    Raises
    ------
    ModelFormatError
        Not a model, truncated or altered (payload digest), another feature version than
        ``expected_feature_version``, or pickled by another scikit-learn minor version
        (scikit-learn supports unpickling only within the same version; estimators' internals
        change between minor releases) or another numpy major version.
    """
    header, payload = _split(data)
    digest = hashlib.sha256(payload).hexdigest()
    if digest != header.payload_sha256:
        raise ModelFormatError(
            f"the model payload's SHA-256 is {digest[:16]}..., the header records "
            f"{header.payload_sha256[:16]}...: the bytes are damaged or altered"
        )
    if expected_feature_version is not None and header.feature_version != expected_feature_version:
        raise ModelFormatError(
            f"the model was trained on feature version {header.feature_version!r}; this code "
            f"computes {expected_feature_version!r}: retrain the model"
        )
    if _minor(header.sklearn_version) != _minor(sklearn.__version__):
        raise ModelFormatError(
            f"the model was saved with scikit-learn {header.sklearn_version}; this process runs "
            f"{sklearn.__version__}, and pickles are only reliable within one minor version: "
            "retrain the model"
        )
    if header.numpy_version.split(".")[0] != np.__version__.split(".")[0]:
        raise ModelFormatError(
            f"the model was saved with numpy {header.numpy_version}; this process runs "
            f"{np.__version__}: retrain the model"
        )
    model = pickle.loads(payload)  # trusted: only bytes written by to_bytes (see module notes)
    return LoadedModel(model=model, header=header)
