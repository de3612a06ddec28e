"""Reading a gait sent as JSON (``POST /classify``) straight into numpy.

Two paths give the same result.

* Fast path, for a single gait: the ``joints`` value is read by one compiled pass
  (``service.modeling.joint_scanner``) that checks its T x 16 x 3 structure and JSON's number
  grammar and converts each number exactly (Clinger's fast path, ``float()`` for the few
  numbers outside it); the rest of the body, with the array cut out, is parsed by orjson. When
  most numbers carry full float64 precision, the scanned (and so already validated) array is
  converted by numpy's float parser in one call instead, if it is written compactly. About ten
  times cheaper than building 14,000 Python floats.
* General path: orjson parses the body and one ``numpy.array`` call converts the joints.

Either way the shape, finiteness, frame-count and fps checks are
``service.core.gait.validate_frames`` (one vectorised pass). Any doubt on the fast path sends
the body to the general path; only when that cannot decide (a ragged array, a string, ``null``
or a JSON ``true``/``false`` somewhere in the body) does a slow walk look for the first
offending element, so that the message can name it.

Accepted shape (INTERFACES.md)::

    {"fps": number, "joints": [[[x, y, z] x 16] x T],
     "joint_names": [16 names] (optional), "units": "m"|"cm"|"mm"|"in"|number (optional)}

and a batch ``{"gaits": [gait, ...]}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
from numpy.typing import NDArray

from service.core.gait import (
    JOINT_INDEX,
    JOINT_NAMES,
    N_JOINTS,
    Gait,
    GaitValidationError,
    validate_frames,
)
from service.modeling.joint_scanner import scan_joints

__all__ = [
    "MAX_BATCH",
    "UNIT_FACTORS",
    "GaitPayloadError",
    "ParsedBody",
    "gait_from_payload",
    "in_metres",
    "parse_classify_body",
]

# Metres per unit for the named units a client may send.
UNIT_FACTORS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
MAX_BATCH = 1000
_GAIT_KEYS = frozenset({"fps", "joints", "joint_names", "units", "id", "source"})


class GaitPayloadError(ValueError):
    """The body is not an acceptable gait; the message names the field and the reason."""


@dataclass(frozen=True)
class ParsedBody:
    """The gaits of one request body and whether it was a batch."""

    gaits: list[Gait]
    batch: bool
    ids: list[str | None]


def parse_classify_body(body: bytes) -> ParsedBody:
    """Parse a ``/classify`` JSON body (one gait or ``{"gaits": [...]}``) into validated gaits.

    Raises
    ------
    GaitPayloadError
        For a body that is not JSON, not an object, or holds a malformed gait; the message says
        which field, what was received and what is allowed.
    """
    if not body:
        raise GaitPayloadError("the body is empty; expected a JSON object with fps and joints")
    fast = _fast_single_gait(body)
    if fast is not None:
        obj, joints = fast
        gait = gait_from_payload(obj, joints_array=joints)
        return ParsedBody(gaits=[gait], batch=False, ids=[_optional_id(obj)])
    return _parse_general(body)


def _parse_general(body: bytes) -> ParsedBody:
    """``parse_classify_body`` without the fast path: orjson, then numpy."""
    try:
        obj = orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        raise GaitPayloadError(f"the body is not valid JSON ({exc})") from exc
    if not isinstance(obj, dict):
        raise GaitPayloadError(
            f"the body is a JSON {_json_type(obj)}; expected an object with fps and joints, "
            'or {"gaits": [...]}'
        )
    # JSON true/false can only be a literal, so their absence from the raw bytes proves that no
    # boolean hides among the numbers (numpy would silently turn one into 1.0 or 0.0).
    may_hold_bools = b"true" in body or b"false" in body
    if "gaits" in obj:
        extra = sorted(set(obj) - {"gaits"})
        if extra:
            raise GaitPayloadError(
                f"a batch body has unexpected field(s) {extra}; expected only 'gaits'"
            )
        items = obj["gaits"]
        if not isinstance(items, list) or not items:
            raise GaitPayloadError(
                f"gaits is a JSON {_json_type(items)}"
                + (" with no elements" if isinstance(items, list) else "")
                + "; expected a non-empty array of gait objects"
            )
        if len(items) > MAX_BATCH:
            raise GaitPayloadError(
                f"gaits has {len(items)} elements; at most {MAX_BATCH} are accepted per request"
            )
        gaits = [
            gait_from_payload(item, where=f"gaits[{i}].", check_bools=may_hold_bools)
            for i, item in enumerate(items)
        ]
        ids = [_optional_id(item) for item in items]
        return ParsedBody(gaits=gaits, batch=True, ids=ids)
    gait = gait_from_payload(obj, check_bools=may_hold_bools)
    return ParsedBody(gaits=[gait], batch=False, ids=[_optional_id(obj)])


def gait_from_payload(
    obj: Any,
    *,
    where: str = "",
    check_bools: bool = True,
    joints_array: NDArray[np.float64] | None = None,
) -> Gait:
    """Validate one gait object (already decoded from JSON) and build the canonical ``Gait``.

    Parameters
    ----------
    obj : Any
        The decoded JSON value; must be an object with ``fps`` and ``joints``.
    where : str
        Prefix for field names in messages (``"gaits[3]."`` inside a batch).
    check_bools : bool
        Look for booleans among the numbers (the caller may know there are none).
    joints_array : ndarray, optional
        The joints, already read by the fast path (``obj["joints"]`` is then a placeholder),
        which has checked that every value is finite.
    """
    if not isinstance(obj, dict):
        raise GaitPayloadError(
            f"{where.rstrip('.') or 'the gait'} is a JSON {_json_type(obj)}; "
            "expected an object with fps and joints"
        )
    missing = [key for key in ("fps", "joints") if key not in obj]
    if missing:
        raise GaitPayloadError(
            f"{where}{missing[0]} is missing; a gait needs fps (a number > 0) and joints "
            f"(an array of frames x {N_JOINTS} joints x 3 coordinates)"
        )
    unknown = sorted(set(obj) - _GAIT_KEYS)
    if unknown:
        raise GaitPayloadError(
            f"{where.rstrip('.') or 'the gait'} has unexpected field(s) {unknown}; "
            f"allowed: {sorted(_GAIT_KEYS)}"
        )
    fps = obj["fps"]
    if isinstance(fps, bool) or not isinstance(fps, int | float):
        raise GaitPayloadError(
            f"{where}fps is {_show(fps)} (a JSON {_json_type(fps)}); expected a number > 0"
        )
    if joints_array is not None:
        array = joints_array
    else:
        array = _joint_array(obj["joints"], where=where, check_bools=check_bools)
    try:
        frames, fps_value = validate_frames(array, fps, known_finite=joints_array is not None)
    except GaitValidationError as exc:
        raise GaitPayloadError(f"{where}{exc}") from exc
    if "joint_names" in obj:
        frames = _reorder(frames, obj["joint_names"], where=where)
    if "units" in obj:
        factor = _unit_factor(obj["units"], where=where)
        frames = in_metres(frames, factor, units=obj["units"], what=f"{where}joints")
    # validate_frames has checked these very values are finite, and in_metres that the units
    # did not overflow them: the Gait need not look at every value again.
    return Gait(frames=frames, fps=fps_value, source="request", known_finite=True)


def in_metres(
    frames: NDArray[np.float64], factor: float, *, units: Any, what: str
) -> NDArray[np.float64]:
    """``frames * factor``, or a GaitPayloadError naming the first finite value that the
    factor overflows (coordinates far too large for the units stated); values that were not
    finite before stay as they are, for the caller's own check to name."""
    with np.errstate(over="ignore"):  # reported below, not as a warning in the server log
        scaled: NDArray[np.float64] = frames * factor
    overflowed = ~np.isfinite(scaled) & np.isfinite(frames)
    if overflowed.any():
        t, j, c = np.argwhere(overflowed)[0].tolist()
        raise GaitPayloadError(
            f"{what} value {float(frames[t, j, c])!r} at frame {t}, joint {JOINT_NAMES[j]}, "
            f"axis {'xyz'[c]} overflows in units {_show(units)} ({factor:g} m each); expected "
            "coordinates in the units stated"
        )
    return scaled


_JOINTS_KEY = b'"joints"'
_NUMBER_BYTES = b"0123456789.-+eE"
_WHITESPACE_BYTES = frozenset((b" ", b"\t", b"\n", b"\r"))
_BRACKETS_TO_SPACES = bytes.maketrans(b"[]", b"  ")
# JSON's number grammar beyond what numpy's parser refuses, checked on the bytes as an array:
# a '+' only right after an exponent's 'e' or 'E', a '.' only between two digits. (A leading
# zero, as in "01", is the one leniency: it reads as 1.)
_PLUS, _DOT, _E, _UPPER_E, _ZERO, _NINE = b"+.eE09"
_FRAME_SKELETON = b"[" + b",".join([b"[,,]"] * N_JOINTS) + b"]"
_PLACEHOLDER = b"0"


def _fast_single_gait(body: bytes) -> tuple[dict[str, Any], NDArray[np.float64]] | None:
    """(the body's object with joints = 0, the (T, 16, 3) joints), or None to take the general
    path. Never raises: anything unusual is left to the general path and its messages."""
    found = body.find(_JOINTS_KEY)
    if found < 0:
        return None
    colon = _after_whitespace(body, found + len(_JOINTS_KEY))
    if body[colon : colon + 1] != b":":
        return None
    start = _after_whitespace(body, colon + 1)
    scanned = scan_joints(body, start)
    if scanned is None:
        return None  # not a T x 16 x 3 array of JSON numbers: the general path says why
    if scanned.frames is not None:
        if body.find(_JOINTS_KEY, scanned.end) >= 0:
            return None  # a second "joints" (in a string?) would make the cut ambiguous
        try:
            obj = orjson.loads(body[:start] + _PLACEHOLDER + body[scanned.end :])
        except orjson.JSONDecodeError:
            return None
        joints = obj.get("joints") if isinstance(obj, dict) else None
        if type(joints) is not int or joints != 0:
            return None
        return obj, scanned.frames
    # Full-precision numbers, already checked by the scan: numpy's parser converts them.
    end = body.find(b"]]]", start)
    if body[start : start + 3] != b"[[[" or end < 0:
        return None
    end += 3
    segment = body[start:end]
    skeleton = segment.translate(None, _NUMBER_BYTES)
    n_frames = (len(skeleton) - 1) // (len(_FRAME_SKELETON) + 1)
    if n_frames < 1 or skeleton != b"[" + b",".join([_FRAME_SKELETON] * n_frames) + b"]":
        return None  # whitespace, strings, literals, a ragged or wrongly shaped array
    if body.find(_JOINTS_KEY, end) >= 0:
        return None  # a second "joints" (in a string?) would make the cut ambiguous
    if not _json_number_grammar(np.frombuffer(segment, dtype=np.uint8)):
        return None
    try:
        values = np.loadtxt([segment.translate(_BRACKETS_TO_SPACES)], delimiter=",")
        obj = orjson.loads(body[:start] + _PLACEHOLDER + body[end:])
    except (ValueError, orjson.JSONDecodeError):
        return None
    joints = obj.get("joints") if isinstance(obj, dict) else None
    if type(joints) is not int or joints != 0 or values.size != n_frames * N_JOINTS * 3:
        return None
    if not np.isfinite(values).all():
        return None  # a number overflowed: orjson refuses it, the general path says so
    return obj, values.reshape(n_frames, N_JOINTS, 3)


def _after_whitespace(body: bytes, i: int) -> int:
    """The index of the first byte at or after ``i`` that is not JSON whitespace (a loop over
    the few there are: ``body[i:].lstrip()`` would copy the rest of the body)."""
    while body[i : i + 1] in _WHITESPACE_BYTES:
        i += 1
    return i


def _json_number_grammar(text: NDArray[np.uint8]) -> bool:
    """The '+' and '.' rules above, for the bytes of an array of numbers (never at its ends)."""
    pluses = np.flatnonzero(text == _PLUS)
    if pluses.size and not np.isin(text[pluses - 1], (_E, _UPPER_E)).all():
        return False
    dots = np.flatnonzero(text == _DOT)
    if not dots.size:
        return True
    before, after = text[dots - 1], text[dots + 1]
    return bool(((before >= _ZERO) & (before <= _NINE) & (after >= _ZERO) & (after <= _NINE)).all())


def _joint_array(joints: Any, *, where: str, check_bools: bool) -> NDArray[np.float64]:
    if not isinstance(joints, list):
        raise GaitPayloadError(
            f"{where}joints is a JSON {_json_type(joints)}; expected an array of frames, each "
            f"{N_JOINTS} joints of [x, y, z]"
        )
    try:
        array = np.array(joints)
    except ValueError:
        _find_bad_element(joints, where=where)
        raise GaitPayloadError(  # the walk found nothing to name; keep a precise generic reason
            f"{where}joints is not a regular (frames, {N_JOINTS}, 3) array of numbers"
        ) from None
    if array.dtype.kind not in "fiu" or (check_bools and _holds_bool(joints)):
        _find_bad_element(joints, where=where)
        raise GaitPayloadError(
            f"{where}joints holds values of type {array.dtype}; expected numbers"
        )
    if array.ndim != 3 or array.shape[1:] != (N_JOINTS, 3):
        # A regular array of the wrong shape: say which axis is off before validate_frames does.
        raise GaitPayloadError(
            f"{where}joints has shape {array.shape}; expected (frames, {N_JOINTS}, 3)"
        )
    return array.astype(np.float64, copy=False)


def _holds_bool(joints: list[Any]) -> bool:
    for frame in joints:
        if not isinstance(frame, list):
            continue
        for joint in frame:
            if isinstance(joint, list):
                for value in joint:
                    if isinstance(value, bool):
                        return True
            elif isinstance(joint, bool):
                return True
    return False


def _find_bad_element(joints: list[Any], *, where: str) -> None:
    """Raise a message naming the first element that breaks the (T, 16, 3)-of-numbers shape."""
    for t, frame in enumerate(joints):
        if not isinstance(frame, list):
            raise GaitPayloadError(
                f"{where}joints[{t}] is {_show(frame)} (a JSON {_json_type(frame)}); "
                f"expected an array of {N_JOINTS} joints"
            )
        if len(frame) != N_JOINTS:
            raise GaitPayloadError(
                f"{where}joints[{t}] has {len(frame)} joints; expected {N_JOINTS}"
            )
        for j, joint in enumerate(frame):
            if not isinstance(joint, list):
                raise GaitPayloadError(
                    f"{where}joints[{t}][{j}] ({JOINT_NAMES[j]}) is {_show(joint)} "
                    f"(a JSON {_json_type(joint)}); expected [x, y, z]"
                )
            if len(joint) != 3:
                raise GaitPayloadError(
                    f"{where}joints[{t}][{j}] ({JOINT_NAMES[j]}) has {len(joint)} "
                    "coordinates; expected 3 ([x, y, z])"
                )
            for c, value in enumerate(joint):
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise GaitPayloadError(
                        f"{where}joints[{t}][{j}][{c}] ({JOINT_NAMES[j]} {'xyz'[c]}) is "
                        f"{_show(value)} (a JSON {_json_type(value)}); expected a number"
                    )


def _reorder(frames: NDArray[np.float64], names: Any, *, where: str) -> NDArray[np.float64]:
    if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
        raise GaitPayloadError(
            f"{where}joint_names is {_show(names)}; expected an array of {N_JOINTS} joint names "
            f"from {list(JOINT_NAMES)}"
        )
    if len(names) != N_JOINTS:
        raise GaitPayloadError(
            f"{where}joint_names has {len(names)} names; expected {N_JOINTS} (one per joint column)"
        )
    unknown = [name for name in names if name not in JOINT_INDEX]
    if unknown:
        raise GaitPayloadError(
            f"{where}joint_names has unknown name(s) {unknown}; allowed: {list(JOINT_NAMES)}"
        )
    if len(set(names)) != N_JOINTS:
        duplicated = sorted({name for name in names if names.count(name) > 1})
        missing = [name for name in JOINT_NAMES if name not in names]
        raise GaitPayloadError(
            f"{where}joint_names repeats {duplicated} and lacks {missing}; "
            f"expected each of the {N_JOINTS} joints once"
        )
    # column k of the body holds joint names[k]; canonical joint i is at column names.index(i)
    order = np.array([names.index(name) for name in JOINT_NAMES])
    reordered: NDArray[np.float64] = np.ascontiguousarray(frames[:, order])
    return reordered


def _unit_factor(units: Any, *, where: str) -> float:
    if isinstance(units, str):
        if units in UNIT_FACTORS:
            return UNIT_FACTORS[units]
        raise GaitPayloadError(
            f"{where}units is {units!r}; expected one of {sorted(UNIT_FACTORS)} or a positive "
            "number of metres per unit"
        )
    if isinstance(units, bool) or not isinstance(units, int | float) or not 0 < units < 1e6:
        raise GaitPayloadError(
            f"{where}units is {_show(units)}; expected one of {sorted(UNIT_FACTORS)} or a "
            "positive number of metres per unit"
        )
    return float(units)


def _optional_id(obj: Mapping[str, Any]) -> str | None:
    value = obj.get("id")
    return None if value is None else str(value)


def _json_type(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    return "object"


def _show(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
