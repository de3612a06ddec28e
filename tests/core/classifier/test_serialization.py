"""Models as bytes: round trip, header, and each refusal."""

from __future__ import annotations

import hashlib
import json
import struct

import numpy as np
import pytest
import sklearn

from service.core.classifier import (
    DominanceClassifier,
    ModelFormatError,
    from_bytes,
    read_header,
    to_bytes,
)
from service.core.classifier.serialization import MAGIC


@pytest.fixture(scope="module")
def fitted(level_table):
    X, y = level_table
    return DominanceClassifier().fit(X, y), X


NAMES = [f"f{i}" for i in range(29)]


def rewrite_header(blob: bytes, **changes: object) -> bytes:
    """The same payload under a header with some fields changed."""
    (length,) = struct.unpack(">I", blob[8:12])
    header = json.loads(blob[12 : 12 + length])
    header.update(changes)
    raw = json.dumps(header).encode()
    return MAGIC + struct.pack(">I", len(raw)) + raw + blob[12 + length :]


def test_round_trip_predicts_identically(fitted):
    model, X = fitted
    blob = to_bytes(model, feature_names=NAMES, feature_version="3", metadata={"accuracy5": 0.6})
    loaded = from_bytes(blob, expected_feature_version="3")
    np.testing.assert_array_equal(loaded.model.predict(X), model.predict(X))
    np.testing.assert_array_equal(loaded.model.predict_proba(X), model.predict_proba(X))
    header = loaded.header
    assert header.feature_names == tuple(NAMES)
    assert header.sklearn_version == sklearn.__version__
    assert header.estimator == "service.core.classifier.estimator.DominanceClassifier"
    assert header.metadata == {"accuracy5": 0.6}


def test_a_mapping_of_models_round_trips(fitted):
    model, _ = fitted
    blob = to_bytes({"level5": model, "level3": model}, feature_names=NAMES, feature_version="3")
    loaded = from_bytes(blob)
    assert set(loaded.model) == {"level5", "level3"}
    assert (
        "level5: service.core.classifier.estimator.DominanceClassifier" in loaded.header.estimator
    )


def test_header_is_readable_without_unpickling(fitted):
    model, _ = fitted
    blob = to_bytes(model, feature_names=NAMES, feature_version="3")
    (length,) = struct.unpack(">I", blob[8:12])
    payload = blob[12 + length :]
    assert read_header(blob).payload_sha256 == hashlib.sha256(payload).hexdigest()


def test_feature_name_count_must_match_the_model(fitted):
    model, _ = fitted
    with pytest.raises(ValueError, match="fitted on 29 features but 3 feature names"):
        to_bytes(model, feature_names=["a", "b", "c"], feature_version="3")


def test_refuses_another_scikit_learn_minor_version(fitted):
    model, _ = fitted
    blob = rewrite_header(
        to_bytes(model, feature_names=NAMES, feature_version="3"), sklearn_version="1.4.2"
    )
    with pytest.raises(ModelFormatError, match=r"saved with scikit-learn 1\.4\.2"):
        from_bytes(blob)


def test_accepts_another_patch_release(fitted):
    model, _ = fitted
    major, minor = sklearn.__version__.split(".")[:2]
    blob = rewrite_header(
        to_bytes(model, feature_names=NAMES, feature_version="3"),
        sklearn_version=f"{major}.{minor}.99",
    )
    assert from_bytes(blob).header.sklearn_version == f"{major}.{minor}.99"


def test_refuses_another_feature_version(fitted):
    model, _ = fitted
    blob = to_bytes(model, feature_names=NAMES, feature_version="2")
    with pytest.raises(ModelFormatError, match="feature version '2'; this code computes '3'"):
        from_bytes(blob, expected_feature_version="3")


def test_refuses_damaged_payload(fitted):
    model, _ = fitted
    blob = bytearray(to_bytes(model, feature_names=NAMES, feature_version="3"))
    blob[-10] ^= 0xFF
    with pytest.raises(ModelFormatError, match="damaged or altered"):
        from_bytes(bytes(blob))


@pytest.mark.parametrize(
    ("blob", "message"),
    [
        (b"PK\x03\x04 not a model", "not a serialised Demeanor model"),
        (MAGIC + b"\x00", "truncated"),
        (MAGIC + struct.pack(">I", 100) + b"{}", "header claims 100 bytes"),
        (MAGIC + struct.pack(">I", 2) + b"{}", "header is unreadable"),
    ],
)
def test_refuses_what_is_not_a_model(blob, message):
    with pytest.raises(ModelFormatError, match=message):
        from_bytes(blob)


def test_refuses_an_unknown_format_version(fitted):
    model, _ = fitted
    blob = rewrite_header(
        to_bytes(model, feature_names=NAMES, feature_version="3"), format_version=2
    )
    with pytest.raises(ModelFormatError, match="format version 2"):
        read_header(blob)


def test_accepts_memoryview_and_bytearray_as_databases_return_them(fitted):
    model, X = fitted
    blob = to_bytes(model, feature_names=NAMES, feature_version="3")
    for wrapped in (memoryview(blob), bytearray(blob)):
        np.testing.assert_array_equal(
            from_bytes(wrapped).model.predict(X[:5]), model.predict(X[:5])
        )
    with pytest.raises(ModelFormatError, match="expected bytes, got str"):
        from_bytes("DMNRMDL1")  # type: ignore[arg-type]
