"""A compiled reader for the ``joints`` array of a /classify body: T x 16 x 3 JSON numbers.

One numba-compiled pass over the bytes checks the array's structure (brackets, commas, JSON
whitespace, exactly 16 joints of 3 numbers per frame), checks every number against JSON's
grammar (RFC 8259 section 6: ``-? (0 | [1-9][0-9]*) (.[0-9]+)? ([eE][+-]?[0-9]+)?``) and converts
it. Conversion is exact, i.e. the correctly rounded float64 that ``float()`` and orjson give:

* Clinger's fast path (W. D. Clinger, "How to read floating point numbers accurately", PLDI
  1990): a number whose decimal digits form an integer m <= 2**53 and whose decimal exponent e
  has |e| <= 22 is m * 10**e (or m / 10**-e). Both operands are exact float64 values (every
  integer up to 2**53 and every power of ten up to 10**22 is representable), and one IEEE 754
  multiplication or division of exact operands is correctly rounded. numba compiles without
  fast-math, so the operation is that single rounding.
* Zero with any exponent is +-0.0 (the sign is kept: ``-0.0`` is negative zero, as in
  ``float``), except the integer literal ``-0``, which orjson and ``json`` read as the integer 0
  and so as +0.0. Integer literals of 19 or more digits fail the scan (orjson refuses integers
  beyond 64 bits), so the general path treats them as it always has.
* Every other number (more than about 15 significant digits, or a large exponent) is marked, and
  the caller converts those tokens with ``float()`` on their bytes; one that overflows to
  infinity fails the scan (orjson refuses it as invalid JSON, and the general path says so).

Anything that is not a regular T x 16 x 3 array of JSON numbers makes the scan fail, and the
caller takes the general path (orjson), whose messages name the offending element.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.compiling import njit_kernel
from service.core.gait import N_JOINTS

__all__ = ["MAX_SLOW_NUMBERS", "ScannedJoints", "scan_joints"]

MAX_SLOW_NUMBERS = 64
# '[' + 16 x '[0,0,0]' + 15 ',' + ']' + ','
_MIN_FRAME_BYTES = 1 + N_JOINTS * 7 + (N_JOINTS - 1) + 2
_MAX_EXACT_MANTISSA = 2**53
_MAX_EXACT_POWER = 22
# Exponent digits beyond this magnitude are only counted (the value is then slow or zero).
_EXPONENT_CAP = 100_000

_compiled: Any = None


def _scan_py(
    buf: NDArray[np.uint8],
    start: int,
    powers: NDArray[np.float64],
    values: NDArray[np.float64],
    slow: NDArray[np.int64],
) -> tuple[int, int, int, int]:
    """(status, end, n_values, n_slow); status 0 = a regular array, else the scan failed.

    ``slow`` receives (index in ``values``, start, stop byte offsets) of each number left to
    ``float()``. ``end`` is one past the closing bracket of the array.
    """
    n = buf.size
    i = start
    count = 0
    n_slow = 0
    frames = 0
    # Whitespace (space, tab, newline, carriage return) is skipped between any two tokens.
    if i >= n or buf[i] != 91:  # '['
        return 1, 0, 0, 0
    i += 1
    while True:
        while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 10 or buf[i] == 13):
            i += 1
        if i >= n or buf[i] != 91:
            return 2, 0, 0, 0
        i += 1
        for joint in range(N_JOINTS):
            while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 10 or buf[i] == 13):
                i += 1
            if i >= n or buf[i] != 91:
                return 3, 0, 0, 0
            i += 1
            for coordinate in range(3):
                while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 10 or buf[i] == 13):
                    i += 1
                token = i
                negative = False
                if i < n and buf[i] == 45:  # '-'
                    negative = True
                    i += 1
                if i >= n or buf[i] < 48 or buf[i] > 57:
                    return 4, 0, 0, 0
                mantissa = 0
                exact = True
                if buf[i] == 48:  # a leading zero stands alone
                    i += 1
                    if i < n and buf[i] >= 48 and buf[i] <= 57:
                        return 5, 0, 0, 0
                else:
                    while i < n and buf[i] >= 48 and buf[i] <= 57:
                        if mantissa <= _MAX_EXACT_MANTISSA:
                            mantissa = mantissa * 10 + (buf[i] - 48)
                        else:
                            exact = False
                        i += 1
                integer = i >= n or (buf[i] != 46 and buf[i] != 101 and buf[i] != 69)
                if integer and i - token > 18 + negative:
                    # An integer literal of 19+ digits: orjson and numpy read integers
                    # beyond 64 bits differently from floats; the general path decides.
                    return 15, 0, 0, 0
                exponent = 0
                if i < n and buf[i] == 46:  # '.'
                    i += 1
                    if i >= n or buf[i] < 48 or buf[i] > 57:
                        return 6, 0, 0, 0
                    while i < n and buf[i] >= 48 and buf[i] <= 57:
                        if mantissa <= _MAX_EXACT_MANTISSA:
                            mantissa = mantissa * 10 + (buf[i] - 48)
                            exponent -= 1
                        else:
                            exact = False
                        i += 1
                if i < n and (buf[i] == 101 or buf[i] == 69):  # 'e' 'E'
                    i += 1
                    exponent_negative = False
                    if i < n and (buf[i] == 43 or buf[i] == 45):
                        exponent_negative = buf[i] == 45
                        i += 1
                    if i >= n or buf[i] < 48 or buf[i] > 57:
                        return 7, 0, 0, 0
                    written = 0
                    while i < n and buf[i] >= 48 and buf[i] <= 57:
                        if written < _EXPONENT_CAP:
                            written = written * 10 + (buf[i] - 48)
                        i += 1
                    exponent += -written if exponent_negative else written
                if mantissa == 0 and exact:
                    value = 0.0
                elif (
                    exact
                    and mantissa <= _MAX_EXACT_MANTISSA
                    and -_MAX_EXACT_POWER <= exponent <= _MAX_EXACT_POWER
                ):
                    if exponent >= 0:
                        value = float(mantissa) * powers[exponent]
                    else:
                        value = float(mantissa) / powers[-exponent]
                else:
                    value = np.nan
                    if 3 * n_slow + 3 <= slow.size:
                        slow[3 * n_slow] = count
                        slow[3 * n_slow + 1] = token
                        slow[3 * n_slow + 2] = i
                    n_slow += 1
                if count >= values.size:
                    return 14, 0, 0, 0
                # "-0" is the integer 0 for orjson and json (so +0.0); "-0.0" is negative zero.
                values[count] = -value if negative and not (integer and value == 0.0) else value
                count += 1
                while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 10 or buf[i] == 13):
                    i += 1
                if coordinate < 2:
                    if i >= n or buf[i] != 44:  # ','
                        return 8, 0, 0, 0
                    i += 1
            if i >= n or buf[i] != 93:  # ']'
                return 9, 0, 0, 0
            i += 1
            while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 10 or buf[i] == 13):
                i += 1
            if joint < N_JOINTS - 1:
                if i >= n or buf[i] != 44:
                    return 10, 0, 0, 0
                i += 1
        if i >= n or buf[i] != 93:
            return 11, 0, 0, 0
        i += 1
        frames += 1
        while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 10 or buf[i] == 13):
            i += 1
        if i < n and buf[i] == 44:
            i += 1
            continue
        if i < n and buf[i] == 93:
            return 0, i + 1, count, n_slow
        return 12, 0, 0, 0


_POWERS = np.array([10.0**k for k in range(_MAX_EXACT_POWER + 1)], dtype=np.float64)


class ScannedJoints:
    """What ``scan_joints`` read: a valid T x 16 x 3 array of JSON numbers ending at ``end``
    (one past its ``]``), with its ``frames`` (T, 16, 3), or None when more than
    ``MAX_SLOW_NUMBERS`` of its numbers lie outside the fast path (full-precision coordinates:
    ``float()`` on each would cost more than converting the whole array in one call)."""

    __slots__ = ("end", "frames")

    def __init__(self, frames: NDArray[np.float64] | None, end: int) -> None:
        self.frames = frames
        self.end = end


def _kernel() -> Any:
    global _compiled
    if _compiled is None:
        _compiled = njit_kernel(_scan_py, nogil=True)
    return _compiled


def scan_joints(body: bytes, start: int) -> ScannedJoints | None:
    """Read the T x 16 x 3 array of JSON numbers that starts at ``body[start]`` (a ``[``).

    Returns None when the bytes there are not such an array (the caller then parses the body
    in general and reports what is wrong); never raises for malformed input.
    """
    # A frame takes at least _MIN_FRAME_BYTES, which bounds the numbers the array can hold.
    capacity = ((len(body) - start) // _MIN_FRAME_BYTES + 1) * N_JOINTS * 3
    values, slow, shared = _scratch(capacity)
    buf = np.frombuffer(body, dtype=np.uint8)
    status, end, count, n_slow = _kernel()(buf, start, _POWERS, values, slow)
    if status != 0 or count == 0:
        return None
    if n_slow > MAX_SLOW_NUMBERS:
        return ScannedJoints(None, end)
    for index, first, stop in slow[: 3 * n_slow].reshape(n_slow, 3).tolist():
        # float() reads JSON's number grammar (a subset of its own) correctly rounded.
        value = float(body[first:stop])
        if math.isinf(value):
            return None  # orjson refuses a number that overflows: the general path says so
        values[index] = value
    frames = values[:count].reshape(count // (3 * N_JOINTS), N_JOINTS, 3)
    return ScannedJoints(frames.copy() if shared else frames, end)


_local = threading.local()
# Bodies up to this many numbers reuse one buffer per thread: a fresh one on every request
# would cost its page faults each time. Larger bodies get their own buffer.
_SCRATCH_NUMBERS = 256 * 1024


def _scratch(capacity: int) -> tuple[NDArray[np.float64], NDArray[np.int64], bool]:
    """(values buffer, slow-number buffer, whether the values buffer is the thread's own)."""
    slow: NDArray[np.int64] | None = getattr(_local, "slow", None)
    if slow is None:
        slow = _local.slow = np.empty(3 * MAX_SLOW_NUMBERS, dtype=np.int64)
    if capacity > _SCRATCH_NUMBERS:
        return np.empty(capacity, dtype=np.float64), slow, False
    values: NDArray[np.float64] | None = getattr(_local, "values", None)
    if values is None or values.size < capacity:
        values = _local.values = np.empty(max(capacity, 16 * 1024), dtype=np.float64)
    return values, slow, True
