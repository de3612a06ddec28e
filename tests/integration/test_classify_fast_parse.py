"""The compiled joints scanner reads exactly what orjson and ``json`` read, and refuses the rest.

References: ``json.loads`` (``float()``, correctly rounded) and orjson for the values, and the
general path of ``parse_classify_body`` (orjson, then numpy) for the outcome of any body,
valid or malformed: the same frames bit for bit, or the same 422 message.
"""

from __future__ import annotations

import json

import numpy as np
import orjson
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.modeling.gait_payload import (
    GaitPayloadError,
    ParsedBody,
    _fast_single_gait,
    _parse_general,
    parse_classify_body,
)
from service.modeling.joint_scanner import MAX_SLOW_NUMBERS, scan_joints

_DIGITS = st.text("0123456789", min_size=1, max_size=24)
_WHITESPACE = st.text(" \t\n\r", max_size=2)


@st.composite
def json_numbers(draw: st.DrawFn) -> str:
    """Any text of JSON's number grammar: signs, leading zero, long digit runs, exponents."""
    kind = draw(st.sampled_from(["grammar", "float", "short"]))
    if kind == "float":
        value = draw(st.floats(allow_nan=False, allow_infinity=False))
        return draw(st.sampled_from([repr(value), orjson.dumps(value).decode()]))
    if kind == "short":  # what clients send: a few decimals
        return f"{draw(st.floats(-3, 3)):.{draw(st.integers(0, 8))}f}"
    sign = draw(st.sampled_from(["", "-"]))
    integer = draw(st.sampled_from("0123456789"))
    if integer != "0":
        integer += draw(st.text("0123456789", max_size=22))
    fraction = draw(st.one_of(st.just(""), _DIGITS.map(lambda d: "." + d)))
    exponent = draw(
        st.one_of(
            st.just(""),
            st.tuples(
                st.sampled_from("eE"),
                st.sampled_from(["", "+", "-"]),
                st.text("0123456789", min_size=1, max_size=4),
            ).map("".join),
        )
    )
    return sign + integer + fraction + exponent


def _joints_text(numbers: list[str], spaces: list[str]) -> str:
    """Frames of 16 joints of 3 numbers, with the given whitespace around every token."""
    space = iter(spaces * (1 + 8 * len(numbers) // max(len(spaces), 1)))
    number = iter(numbers)

    def w() -> str:
        return next(space)

    frames = []
    for _ in range(len(numbers) // 48):
        joints = [
            "[" + ",".join(w() + next(number) + w() for _ in range(3)) + "]" for _ in range(16)
        ]
        frames.append(w() + "[" + ",".join(w() + joint + w() for joint in joints) + "]" + w())
    return "[" + ",".join(frames) + "]"


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    numbers=st.lists(json_numbers(), min_size=48, max_size=96).map(
        lambda ns: ns[: len(ns) // 48 * 48]
    ),
    spaces=st.lists(_WHITESPACE, min_size=1, max_size=8),
)
def test_scanner_values_equal_json_and_orjson_bit_for_bit(
    numbers: list[str], spaces: list[str]
) -> None:
    text = _joints_text(numbers, spaces)
    body = ('{"fps":30,"joints":' + text + "}").encode()
    expected = np.array(json.loads(body)["joints"], dtype=np.float64)
    scanned = scan_joints(body, body.index(b"["))
    if scanned is None:
        # Only integer literals of 19+ digits and numbers overflowing to infinity (orjson
        # refuses them) are left to the general path.
        assert not np.isfinite(expected).all() or any(
            len(n.lstrip("-")) >= 19 and n.lstrip("-").isdigit() for n in numbers
        )
        assert _outcome(parse_classify_body, body) == _outcome(_parse_general, body)
        return
    assert body[scanned.end :] == b"}"
    if scanned.frames is None:  # full precision: too many numbers for float() one by one
        assert sum(len(n.lstrip("-").split("e")[0].split("E")[0]) > 15 for n in numbers) > 0
        return
    assert scanned.frames.shape == expected.shape
    # Compare the bits: -0.0 must stay negative zero, and no value may be off by one ulp.
    np.testing.assert_array_equal(scanned.frames.view(np.int64), expected.view(np.int64))
    finite = np.isfinite(expected).all()
    if finite:  # orjson refuses numbers that overflow to infinity
        reference = np.array(orjson.loads(body)["joints"], dtype=np.float64)
        np.testing.assert_array_equal(scanned.frames.view(np.int64), reference.view(np.int64))


def _outcome(parse: object, body: bytes) -> tuple[str, object]:
    try:
        parsed = parse(body)  # type: ignore[operator]
    except GaitPayloadError as exc:
        return "error", str(exc)
    assert isinstance(parsed, ParsedBody)
    return "ok", [gait.frames.view(np.int64).tobytes() for gait in parsed.gaits]


_VALID = orjson.dumps(
    {"fps": 30, "joints": np.round(np.random.default_rng(3).normal(size=(20, 16, 3)), 4).tolist()}
)
# Full float64 precision: the scan validates, numpy's parser converts the whole array.
_VALID_FULL = orjson.dumps(
    {"fps": 30, "joints": np.random.default_rng(4).normal(size=(20, 16, 3)).tolist()}
)
_MUTATIONS = b' \n+-.eE0179,[]{}":tfnx'


@pytest.mark.parametrize("valid", [_VALID, _VALID_FULL], ids=["decimals", "full-precision"])
@settings(max_examples=300, deadline=None)
@given(
    where=st.floats(0, 1, exclude_max=True),
    action=st.sampled_from(["insert", "replace", "delete"]),
    byte=st.sampled_from(list(_MUTATIONS)),
)
def test_malformed_bodies_answer_what_the_general_path_answers(
    valid: bytes, where: float, action: str, byte: int
) -> None:
    position = int(where * len(valid))
    if action == "insert":
        body = valid[:position] + bytes([byte]) + valid[position:]
    elif action == "replace":
        body = valid[:position] + bytes([byte]) + valid[position + 1 :]
    else:
        body = valid[:position] + valid[position + 1 :]
    assert _outcome(parse_classify_body, body) == _outcome(_parse_general, body)


@pytest.mark.parametrize("valid", [_VALID, _VALID_FULL], ids=["decimals", "full-precision"])
@pytest.mark.parametrize("number", [b"1e999", b"-2.5e400", b"1" * 400 + b".0"])
def test_a_number_overflowing_to_infinity_is_invalid_json_on_both_paths(
    valid: bytes, number: bytes
) -> None:
    body = valid.replace(b"[[[", b"[[[" + number + b",", 1).replace(b",", b"", 0)
    first = body.index(b"[[[") + 3
    # keep three coordinates: drop the number that followed the inserted one
    comma = body.index(b",", first + len(number) + 1)
    body = body[: first + len(number) + 1] + body[comma + 1 :]
    outcome = _outcome(parse_classify_body, body)
    assert outcome == _outcome(_parse_general, body)
    assert outcome[0] == "error" and "not valid JSON" in str(outcome[1])


@pytest.mark.parametrize(
    ("number", "expected"),
    [
        (b"-0", 0.0),  # the integer 0 for json and orjson
        (b"-0.0", -0.0),
        (b"-0.0e-999", -0.0),
        (b"0e999", 0.0),
        (b"9007199254740993", 9007199254740992.0),  # 2**53 + 1 rounds to even
        (b"0.1", 0.1),
        (b"1e22", 1e22),
        (b"1e23", 1e23),  # 10**23 is not exact: float() converts it
        (b"2.2250738585072011e-308", 2.2250738585072011e-308),
        # exactly halfway between 1 and the next float: ties to even; one digit more rounds up
        (b"1.00000000000000011102230246251565404236316680908203125", 1.0),
        (b"1.00000000000000011102230246251565404236316680908203126", 1.0000000000000002),
    ],
)
def test_edge_numbers(number: bytes, expected: float) -> None:
    joints = b"[[" + b",".join([b"[" + b",".join([number] * 3) + b"]"] * 16) + b"]]"
    scanned = scan_joints(joints, 0)
    assert scanned is not None and scanned.frames is not None
    assert scanned.end == len(joints)
    want = np.full((1, 16, 3), expected)
    np.testing.assert_array_equal(scanned.frames.view(np.int64), want.view(np.int64))


def test_full_precision_body_is_converted_whole_and_exactly() -> None:
    frames = np.random.default_rng(4).normal(size=(40, 16, 3))  # 17 significant digits
    body = orjson.dumps({"fps": 30, "joints": frames.tolist()})
    scanned = scan_joints(body, body.index(b"[[["))
    assert scanned is not None and scanned.frames is None  # more than MAX_SLOW_NUMBERS
    assert frames.size > MAX_SLOW_NUMBERS
    (gait,) = parse_classify_body(body).gaits
    np.testing.assert_array_equal(gait.frames, frames)


def test_whitespace_inside_the_joints_takes_the_fast_path() -> None:
    frames = np.round(np.random.default_rng(5).normal(size=(20, 16, 3)), 3)
    body = json.dumps({"fps": 30, "joints": frames.tolist()}, indent=1).encode()
    fast = _fast_single_gait(body)
    assert fast is not None
    np.testing.assert_array_equal(fast[1], frames)


@pytest.mark.parametrize(
    "joints",
    [b"[]", b"[[]]", b"[[[1,2,3]]]", b"[[[1,2,3,4]" + b",[1,2,3]" * 15 + b"]]", b"[[[1,2"],
)
def test_irregular_arrays_are_left_to_the_general_path(joints: bytes) -> None:
    assert scan_joints(joints, 0) is None


def _number_shapes() -> list[str]:
    """One number of every shape around the word-at-a-time reader's limits: signs, 1 to 9
    integer digits, 0 to 9 decimals, with and without an exponent (digits drawn at random)."""
    rng = np.random.default_rng(11)

    def digits(count: int, *, lead: bool) -> str:
        text = "".join(str(d) for d in rng.integers(0, 10, count))
        return str(rng.integers(1, 10)) + text[1:] if lead and count > 1 else text

    shapes = []
    for sign in ("", "-"):
        for integer in range(1, 10):
            for decimals in range(10):
                for exponent in ("", "e5", "E-3", "e+2"):
                    whole = digits(integer, lead=True)
                    fraction = "." + digits(decimals, lead=False) if decimals else ""
                    shapes.append(sign + whole + fraction + exponent)
    return [*shapes, "0", "-0", "0.0", "-0.0", "0.000001", "-0.0000001", "1234567.1234567"]


@pytest.mark.parametrize("at_end", [False, True], ids=["inside", "last-in-buffer"])
def test_every_number_shape_reads_as_float_reads_it(at_end: bool) -> None:
    # The reader loads 8 or 16 bytes past a number's start; the last numbers of a buffer take
    # its byte-at-a-time path. Each shape is read inside a frame and as the buffer's last.
    for number in _number_shapes():
        numbers = ["0.5"] * 47 + [number] if at_end else [number] + ["0.5"] * 47
        joints = _joints_text(numbers, [""]).encode()
        scanned = scan_joints(joints, 0)
        assert scanned is not None and scanned.frames is not None, number
        assert scanned.end == len(joints)
        got = scanned.frames.reshape(-1)[47 if at_end else 0]
        want = 0.0 if number == "-0" else float(number)  # "-0" is the integer 0
        assert np.float64(got).view(np.int64) == np.float64(want).view(np.int64), number


@pytest.mark.parametrize(
    "number",
    [b"01", b"-01.5", b"00.5", b"1.", b"-", b"-.5", b".5", b"1.e5", b"1e", b"1.5e+", b"+1", b"1-"]
    + [b"1.5" + bytes([byte]) for byte in (0x2F, 0x3A, 0xFA, 0xFF)]  # around the digits; carries
    + [bytes([byte]) + b"5" for byte in (0xFA, 0xFF)],
)
def test_malformed_numbers_fail_the_scan(number: bytes) -> None:
    for at_end in (False, True):
        numbers = [b"0.5"] * 47
        numbers.insert(47 if at_end else 0, number)
        joints = _joints_text([n.decode("latin-1") for n in numbers], [""]).encode("latin-1")
        assert scan_joints(joints, 0) is None, (number, at_end)
