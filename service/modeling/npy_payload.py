"""Reading a gait sent as a binary ``.npy`` body (``POST /classify``, ``application/x-npy``).

The body is one NumPy ``.npy`` file (format versions 1.0-3.0): a (T, 16, 3) array of float32 or
float64 joint positions in the canonical joint order; the capture rate (and optionally the
units) come as query parameters, ``?fps=30&units=cm``. The array is read in place
(``np.frombuffer``) and never unpickled: only the two float dtypes are accepted, whatever the
header says. A native-endian C-order array is converted to float64 and checked for finiteness in
one compiled pass (``frame_kernels.finite_float64``); any other goes through numpy.

The header is checked strictly: the magic string, a known version, a header length inside the
body, a Python dict literal with exactly the keys ``descr``, ``fortran_order`` and ``shape``
(numpy's own form is matched by a regular expression; anything else goes through
``ast.literal_eval``, which evaluates literals only), and a data length equal to what the shape
and dtype need. Every malformed case raises ``GaitPayloadError`` naming what was wrong.
"""

from __future__ import annotations

import ast
import functools
import math
import re
import struct
import urllib.parse
from collections.abc import Mapping
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from service.core.gait import (
    JOINT_NAMES,
    MAX_FPS,
    MIN_FPS,
    N_JOINTS,
    Gait,
    GaitValidationError,
)
from service.core.gait.frame_kernels import finite_float64
from service.modeling.gait_minimum import CLASSIFY_MINIMUM
from service.modeling.gait_payload import UNIT_FACTORS, GaitPayloadError, in_metres

__all__ = ["NPY_CONTENT_TYPE", "NPY_QUERY_PARAMETERS", "gait_from_npy", "query_fields"]

NPY_CONTENT_TYPE: Final = "application/x-npy"
NPY_QUERY_PARAMETERS: Final = ("fps", "units")

_MAGIC: Final = b"\x93NUMPY"
# Version -> (bytes of the header-length field, struct format of it, header text encoding).
_VERSIONS: Final = {
    (1, 0): (2, "<H", "latin1"),
    (2, 0): (4, "<I", "latin1"),
    (3, 0): (4, "<I", "utf8"),
}
# A (T, 16, 3) header is under 128 bytes; anything much longer is not one.
_MAX_HEADER_BYTES: Final = 4096
_DTYPES: Final[dict[str, np.dtype[Any]]] = {
    "<f8": np.dtype("<f8"),
    "<f4": np.dtype("<f4"),
    ">f8": np.dtype(">f8"),
    ">f4": np.dtype(">f4"),
}
# The header as numpy writes it: "{'descr': '<f8', 'fortran_order': False, 'shape': (300, 16, 3), }"
# padded with spaces and ended by a newline.
_NUMPY_HEADER: Final = re.compile(
    r"\{'descr': '([^']*)', 'fortran_order': (True|False), 'shape': \(([0-9, ]*)\), \} *\n?"
)
_HEADER_KEYS: Final = frozenset({"descr", "fortran_order", "shape"})


def gait_from_npy(body: bytes, query: Mapping[str, str], repeated: set[str]) -> Gait:
    """The validated ``Gait`` of a ``.npy`` body and its query parameters.

    Parameters
    ----------
    body : bytes
        The whole request body.
    query : mapping
        The query parameters (``fps`` required, ``units`` optional; no others).
    repeated : set of str
        Names of the query parameters that were given more than once.

    Raises
    ------
    GaitPayloadError
        For a malformed body or query; the message names the part and what is allowed.
    Unprocessable
        When the gait is shorter than ``CLASSIFY_MINIMUM``.
    """
    fps = _fps(query, repeated)
    array = _read_npy(body)
    CLASSIFY_MINIMUM.check(array.shape[0], fps)
    if "units" not in query and array.dtype.isnative and array.flags.c_contiguous:
        # The common body: converted and checked for finiteness in one compiled pass (a
        # non-finite value goes on to the path below, which says where it is).
        converted = finite_float64(array)
        if converted is not None:
            return Gait(frames=converted, fps=fps, source="request", known_finite=True)
    # The kernels want native float64 in C order; a little-endian float64 C array is one already.
    frames = np.ascontiguousarray(array, dtype=np.float64)
    if "units" in query:
        factor = _units(query["units"], repeated)
        frames = in_metres(frames, factor, units=query["units"], what="the .npy array")
    try:
        return Gait(frames=frames, fps=fps, source="request")
    except GaitValidationError as exc:
        finite = np.isfinite(frames)
        if not finite.all():
            t, j, c = np.argwhere(~finite)[0].tolist()
            raise GaitPayloadError(
                f"the .npy array contains a non-finite value ({float(frames[t, j, c])}) at "
                f"frame {t}, joint {JOINT_NAMES[j]}, axis {'xyz'[c]}; expected finite numbers"
            ) from exc
        # validate_frames speaks of "joints": here they are the .npy array.
        raise GaitPayloadError(str(exc).replace("joints", "the .npy array", 1)) from exc


def query_fields(raw: bytes) -> tuple[dict[str, str], set[str]]:
    """(fields, names given more than once) of a raw query string (``scope["query_string"]``).

    What ``urllib.parse.parse_qsl`` gives (the last of repeated names kept), but with the
    common case of a short unescaped query such as ``fps=30`` read by a plain split.
    """
    text = raw.decode("latin1")
    if "%" in text or "+" in text:
        pairs = urllib.parse.parse_qsl(text, keep_blank_values=True)
    else:
        pairs = [
            (name, value)
            for name, _, value in (part.partition("=") for part in text.split("&") if part)
        ]
    fields: dict[str, str] = {}
    repeated: set[str] = set()
    for name, value in pairs:
        if name in fields:
            repeated.add(name)
        fields[name] = value
    return fields, repeated


def _fps(query: Mapping[str, str], repeated: set[str]) -> float:
    unknown = sorted(set(query) - set(NPY_QUERY_PARAMETERS))
    if unknown:
        raise GaitPayloadError(
            f"unexpected query parameter(s) {unknown} with an {NPY_CONTENT_TYPE} body; "
            f"allowed: {list(NPY_QUERY_PARAMETERS)}"
        )
    if "fps" not in query:
        raise GaitPayloadError(
            f"fps is missing: with an {NPY_CONTENT_TYPE} body the capture rate is a query "
            "parameter, e.g. POST /classify?fps=30"
        )
    if "fps" in repeated:
        raise GaitPayloadError("fps is given more than once in the query; give it once")
    text = query["fps"]
    try:
        fps = float(text)
    except ValueError:
        fps = math.nan
    if not math.isfinite(fps) or not MIN_FPS <= fps <= MAX_FPS:
        raise GaitPayloadError(
            f"fps is {_show(text)}; expected a number between {MIN_FPS:g} and {MAX_FPS:g} "
            "(frames per second)"
        )
    return fps


def _units(text: str, repeated: set[str]) -> float:
    if "units" in repeated:
        raise GaitPayloadError("units is given more than once in the query; give it once")
    if text in UNIT_FACTORS:
        return UNIT_FACTORS[text]
    try:
        factor = float(text)
    except ValueError:
        factor = math.nan
    if not 0 < factor < 1e6:  # also false for NaN
        raise GaitPayloadError(
            f"units is {_show(text)}; expected one of {sorted(UNIT_FACTORS)} or a positive "
            "number of metres per unit"
        )
    return factor


def _read_npy(body: bytes) -> NDArray[np.floating[Any]]:
    """The (T, 16, 3) array of a ``.npy`` body: a read-only view of it, in the body's dtype."""
    if not body:
        raise GaitPayloadError(
            f"the body is empty; expected a .npy file of (frames, {N_JOINTS}, 3) float32 or "
            "float64 joint positions"
        )
    if not body.startswith(_MAGIC) or len(body) < len(_MAGIC) + 2:
        raise GaitPayloadError(
            "the body is not a .npy file (it does not begin with the magic string "
            "\\x93NUMPY); write it with numpy.save, or send JSON"
        )
    version = (body[6], body[7])
    if version not in _VERSIONS:
        raise GaitPayloadError(
            f"the .npy format version is {version[0]}.{version[1]}; expected 1.0, 2.0 or 3.0"
        )
    size_bytes, size_format, encoding = _VERSIONS[version]
    start = 8 + size_bytes
    if len(body) < start:
        raise GaitPayloadError("the .npy body ends inside its header; the file is truncated")
    (header_length,) = struct.unpack(size_format, body[8:start])
    data_start = start + header_length
    if header_length > _MAX_HEADER_BYTES or data_start > len(body):
        raise GaitPayloadError(
            f"the .npy header claims {header_length} bytes, but the body has "
            f"{len(body) - start} after the magic string and version; the file is truncated "
            "or not a .npy file"
        )
    descr, fortran_order, shape = _header(body[start:data_start], encoding)
    dtype = _DTYPES.get(descr) if isinstance(descr, str) else None
    if dtype is None:
        raise GaitPayloadError(
            f"the .npy array has dtype {descr!r}; expected float64 ('<f8') or float32 "
            "('<f4'), little- or big-endian"
        )
    if len(shape) != 3 or shape[1:] != (N_JOINTS, 3):
        raise GaitPayloadError(
            f"the .npy array has shape {shape}; expected (frames, {N_JOINTS}, 3) in the "
            "canonical joint order"
        )
    expected = math.prod(shape) * dtype.itemsize
    if len(body) - data_start != expected:
        raise GaitPayloadError(
            f"the .npy data has {len(body) - data_start} bytes; its header's shape {shape} "
            f"and dtype {descr!r} need exactly {expected}"
        )
    flat = np.frombuffer(body, dtype=dtype, offset=data_start)
    return flat.reshape(shape[::-1]).transpose() if fortran_order else flat.reshape(shape)


@functools.lru_cache(maxsize=64)
def _header(raw: bytes, encoding: str) -> tuple[Any, bool, tuple[int, ...]]:
    """(descr, fortran_order, shape) of a ``.npy`` header, checked to be exactly those keys.

    Cached: a client sends the same header with every gait of a length (a malformed header
    raises, and exceptions are not cached)."""
    try:
        text = raw.decode(encoding)
    except UnicodeDecodeError as exc:
        raise GaitPayloadError(f"the .npy header is not {encoding} text ({exc})") from exc
    match = _NUMPY_HEADER.fullmatch(text)
    if match is not None:
        numbers = [part.strip() for part in match.group(3).split(",")]
        if numbers and numbers[-1] == "":
            numbers.pop()
        if all(number.isdigit() for number in numbers):
            return match.group(1), match.group(2) == "True", tuple(int(n) for n in numbers)
    try:
        header = ast.literal_eval(text)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        header = None
    if not isinstance(header, dict) or set(header) != _HEADER_KEYS:
        raise GaitPayloadError(
            "the .npy header is not a dict of exactly 'descr', 'fortran_order' and 'shape' "
            f"(received {_show(text.strip())}); write the file with numpy.save"
        )
    shape = header["shape"]
    if not isinstance(shape, tuple) or not all(type(n) is int and n >= 0 for n in shape):
        raise GaitPayloadError(
            f"the .npy header's shape is {_show(shape)}; expected a tuple of sizes"
        )
    if not isinstance(header["fortran_order"], bool):
        raise GaitPayloadError(
            f"the .npy header's fortran_order is {_show(header['fortran_order'])}; expected "
            "True or False"
        )
    return header["descr"], header["fortran_order"], shape


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
