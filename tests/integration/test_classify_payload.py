"""The /classify body parser: orjson straight into numpy, with a message for each malformed gait."""

from __future__ import annotations

import json

import numpy as np
import orjson
import pytest

from service.core.gait import JOINT_NAMES
from service.modeling.gait_payload import (
    GaitPayloadError,
    _fast_single_gait,
    parse_classify_body,
)


def _frames(n: int = 10, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, 16, 3))


def _body(**fields: object) -> bytes:
    obj: dict[str, object] = {"fps": 30.0, "joints": _frames().tolist()}
    obj.update(fields)
    return orjson.dumps({k: v for k, v in obj.items() if v is not ...})


def test_well_formed_gait_round_trips_exactly() -> None:
    frames = _frames()
    parsed = parse_classify_body(orjson.dumps({"fps": 120, "joints": frames.tolist()}))
    assert not parsed.batch
    (gait,) = parsed.gaits
    assert gait.fps == 120.0
    np.testing.assert_array_equal(gait.frames, frames)


def test_integer_coordinates_are_numbers() -> None:
    joints = np.arange(2 * 16 * 3).reshape(2, 16, 3)
    (gait,) = parse_classify_body(orjson.dumps({"fps": 30, "joints": joints.tolist()})).gaits
    assert gait.frames.dtype == np.float64
    np.testing.assert_array_equal(gait.frames, joints.astype(float))


def test_joint_names_reorder_into_canonical_order() -> None:
    frames = _frames()
    permutation = np.random.default_rng(1).permutation(16)
    names = [JOINT_NAMES[k] for k in permutation]
    body = orjson.dumps(
        {"fps": 30, "joints": frames[:, permutation].tolist(), "joint_names": names}
    )
    (gait,) = parse_classify_body(body).gaits
    np.testing.assert_array_equal(gait.frames, frames)


@pytest.mark.parametrize(
    ("units", "factor"), [("cm", 0.01), ("mm", 0.001), ("in", 0.0254), (2.5, 2.5)]
)
def test_units_scale_to_metres(units: object, factor: float) -> None:
    frames = _frames()
    (gait,) = parse_classify_body(_body(joints=frames.tolist(), units=units)).gaits
    np.testing.assert_allclose(gait.frames, frames * factor, rtol=0, atol=1e-15)


def test_batch_keeps_order_and_ids() -> None:
    a, b = _frames(seed=1), _frames(n=5, seed=2)
    body = orjson.dumps(
        {"gaits": [{"fps": 30, "joints": a.tolist(), "id": "a"}, {"fps": 60, "joints": b.tolist()}]}
    )
    parsed = parse_classify_body(body)
    assert parsed.batch
    assert parsed.ids == ["a", None]
    np.testing.assert_array_equal(parsed.gaits[1].frames, b)
    assert parsed.gaits[1].fps == 60.0


def _with(path: tuple[int, int, int], value: object) -> list:
    joints = _frames().tolist()
    t, j, c = path
    joints[t][j][c] = value
    return joints


MALFORMED = {
    "not json": (b"{fps: 30", "not valid JSON"),
    "empty": (b"", "empty"),
    "array body": (b"[1, 2]", "JSON array; expected an object"),
    "missing fps": (_body(fps=...), "fps is missing"),
    "missing joints": (_body(joints=...), "joints is missing"),
    "unknown field": (_body(colour="red"), "unexpected field(s) ['colour']"),
    "fps string": (_body(fps="30"), "fps is '30' (a JSON string)"),
    "fps bool": (_body(fps=True), "fps is true (a JSON boolean)"),
    "fps zero": (_body(fps=0), "fps is 0.0; expected a finite number between"),
    "fps huge": (_body(fps=1e9), "fps is 1000000000.0"),
    "joints object": (_body(joints={"a": 1}), "joints is a JSON object"),
    "too few frames": (_body(joints=_frames(1).tolist()), "1 frame(s); expected at least 2"),
    "no frames": (_body(joints=[]), "joints has shape (0,)"),
    "15 joints": (_body(joints=_frames()[:, :15].tolist()), "shape (10, 15, 3)"),
    "ragged frame": (
        _body(joints=[*_frames().tolist()[:3], _frames().tolist()[0][:15]]),
        "joints[3] has 15 joints; expected 16",
    ),
    "2 coordinates": (
        _body(joints=[[[0.0, 1.0]] * 16] * 3),
        "shape (3, 16, 2)",
    ),
    "ragged coordinates": (
        _body(joints=_with((2, 4, 0), [1.0, 2.0])),
        "joints[2][4][0] (left_shoulder x) is [1.0, 2.0] (a JSON array); expected a number",
    ),
    "joint with 2 coordinates": (
        _body(
            joints=[
                *_frames().tolist()[:2],
                [*_frames().tolist()[0][:5], [1.0, 2.0], *_frames().tolist()[0][6:]],
            ]
        ),
        "joints[2][5] (left_elbow) has 2 coordinates; expected 3",
    ),
    "bool among numbers": (
        _body(joints=_with((4, 3, 1), True)),
        "joints[4][3][1] (head y) is true (a JSON boolean); expected a number",
    ),
    "string among numbers": (
        _body(joints=_with((0, 15, 2), "1.5")),
        "joints[0][15][2] (right_foot z) is '1.5' (a JSON string); expected a number",
    ),
    "null among numbers": (
        _body(joints=_with((9, 0, 0), None)),
        "joints[9][0][0] (root x) is null (a JSON null); expected a number",
    ),
    "overflowing number": (
        b'{"fps": 30, "joints": [[[1e999, 0, 0]]]}',
        "not valid JSON",
    ),
    "unknown joint name": (
        _body(joint_names=[*JOINT_NAMES[:15], "tail"]),
        "unknown name(s) ['tail']",
    ),
    "repeated joint name": (
        _body(joint_names=[*JOINT_NAMES[:15], "root"]),
        "repeats ['root'] and lacks ['right_foot']",
    ),
    "15 joint names": (_body(joint_names=list(JOINT_NAMES[:15])), "joint_names has 15 names"),
    "joint names not strings": (_body(joint_names=list(range(16))), "joint_names is [0, 1,"),
    "unknown units": (_body(units="furlong"), "units is 'furlong'"),
    "negative units": (_body(units=-1), "units is -1"),
    "units overflowing a coordinate": (
        _body(
            joints=np.where(np.arange(480).reshape(10, 16, 3) == 100, 1e306, 0.5).tolist(),
            units=1000,
        ),
        "joints value 1e+306 at frame 2, joint spine, axis y overflows in units 1000",
    ),
    "empty batch": (orjson.dumps({"gaits": []}), "gaits is a JSON array with no elements"),
    "batch item bad": (
        orjson.dumps({"gaits": [{"fps": 30, "joints": _frames().tolist()}, {"fps": 30}]}),
        "gaits[1].joints is missing",
    ),
    "batch with extra": (orjson.dumps({"gaits": [], "fps": 3}), "unexpected field(s) ['fps']"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_each_malformed_gait_is_named(case: str) -> None:
    body, expected = MALFORMED[case]
    with pytest.raises(GaitPayloadError) as info:
        parse_classify_body(body)
    assert expected in str(info.value)


def test_bool_check_is_not_fooled_by_a_string_containing_true() -> None:
    # "true" in the raw bytes (inside a string) triggers the slow check, which then passes.
    frames = _frames()
    (gait,) = parse_classify_body(_body(joints=frames.tolist(), source="true story")).gaits
    np.testing.assert_array_equal(gait.frames, frames)


def _general(body: bytes) -> np.ndarray:
    obj = orjson.loads(body)
    return np.array(obj["joints"], dtype=np.float64)


@pytest.mark.parametrize("decimals", [None, 5, 2, 0])
def test_fast_path_reads_exactly_what_the_general_path_reads(decimals: int | None) -> None:
    frames = _frames(30, seed=5) * np.array([1e-7, 1.0, 1e6])  # exponents in the text
    if decimals is not None:
        frames = np.round(frames, decimals)
    body = orjson.dumps({"fps": 30, "joints": frames.tolist(), "units": "m"})
    fast = _fast_single_gait(body)
    assert fast is not None  # compact bodies take the fast path
    np.testing.assert_array_equal(fast[1], _general(body))
    (gait,) = parse_classify_body(body).gaits
    np.testing.assert_array_equal(gait.frames, _general(body))


@pytest.mark.parametrize(
    "numbers",
    [b"1E-05", b"-0", b"0", b"7", b"1e5", b"-2.5E+3", b"0.0", b"123456789012"],
)
def test_fast_path_accepts_every_json_number_form(numbers: bytes) -> None:
    text = b",".join([numbers] * 3)
    joints = b"[" + b",".join([b"[" + b",".join([b"[" + text + b"]"] * 16) + b"]"] * 2) + b"]"
    body = b'{"fps":30,"joints":' + joints + b"}"
    fast = _fast_single_gait(body)
    assert fast is not None
    np.testing.assert_array_equal(fast[1], _general(body))


@pytest.mark.parametrize(
    "numbers",
    [b"+1", b".5", b"1.", b"-.5", b"1.e5", b"1e", b"--1", b"1.2.3", b"0x1", b"nan", b"1+2"],
)
def test_fast_path_leaves_non_json_numbers_to_orjson(numbers: bytes) -> None:
    text = b",".join([b"1", numbers, b"1"])
    joints = b"[" + b",".join([b"[" + b",".join([b"[" + text + b"]"] * 16) + b"]"] * 2) + b"]"
    body = b'{"fps":30,"joints":' + joints + b"}"
    assert _fast_single_gait(body) is None
    with pytest.raises(GaitPayloadError, match="not valid JSON"):
        parse_classify_body(body)


def test_fast_path_declines_what_it_cannot_prove() -> None:
    frames = _frames(4)
    spaced = json.dumps({"fps": 30, "joints": frames.tolist()}).encode()  # ", " separators
    assert _fast_single_gait(spaced) is None
    np.testing.assert_array_equal(parse_classify_body(spaced).gaits[0].frames, frames)
    # a second "joints" (here inside a string) makes the cut ambiguous
    tricky = orjson.dumps({"source": 'x"joints', "fps": 30, "joints": frames.tolist()})
    assert _fast_single_gait(tricky) is None
    np.testing.assert_array_equal(parse_classify_body(tricky).gaits[0].frames, frames)
    # the rest of the body is still parsed strictly
    broken = orjson.dumps({"fps": 30, "joints": frames.tolist()})[:-1] + b",}"
    with pytest.raises(GaitPayloadError, match="not valid JSON"):
        parse_classify_body(broken)
    overflow = orjson.dumps({"fps": 30, "joints": frames.tolist()}).replace(
        b"[[[", b"[[[1e999,0,0],[", 1
    )
    assert b"1e999" in overflow
    with pytest.raises(GaitPayloadError):
        parse_classify_body(overflow)
