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

What clients send (an optional sign, a few integer digits, up to 7 decimals) is read 8 bytes at
a time, as simdjson reads digits: the digit run's length from one word by bit arithmetic and a
count of trailing zeros, its value by three multiplications; no branch per byte. Other numbers
are read a byte at a time. Both readers give the same bits (tests compare every shape with
``float``). That made the scan of a 300-frame gait about 1.6 times faster (BENCHMARKS.md).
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
# The kernel's callees, compiled by ``_kernel`` and inlined into it.
_jit_address: Any = None
_jit_load_byte: Any = None
_jit_load_word: Any = None
_jit_trailing_zeros: Any = None
_jit_word_at: Any = None
_jit_non_digits: Any = None
_jit_digits_value: Any = None
_jit_space_end: Any = None
_jit_common_number: Any = None
_jit_any_number: Any = None
_build_lock = threading.Lock()

# Eight bytes at a time (SWAR), as simdjson and fast_float read digits: bytes in a uint64,
# the first byte lowest. Every constant is a uint64, so that numba keeps the arithmetic in
# uint64 (a Python int beside a uint64 would make it float64).
_U = np.uint64
_ASCII_ZEROS = _U(0x3030303030303030)
_HIGH_NIBBLES = _U(0xF0F0F0F0F0F0F0F0)
_PLUS_SIX = _U(0x0606060606060606)
_ALL_THREES = _U(0x3333333333333333)
_EVERY_FOURTH_BYTE = _U(0x000000FF000000FF)
_PAIRS_HIGH = _U(100 + (1_000_000 << 32))
_PAIRS_LOW = _U(1 + (10_000 << 32))
_LOW_BYTE = _U(0xFF)
_LAST_BYTE = _U(0xFF << 56)
_ZERO, _ONE, _THREE, _FOUR, _SEVEN, _EIGHT = (_U(k) for k in (0, 1, 3, 4, 7, 8))
_TEN, _SIXTEEN, _THIRTY_TWO, _FIFTY_SIX = (_U(k) for k in (10, 16, 32, 56))
_MINUS, _DOT, _LOWER_E, _UPPER_E, _DIGIT_ZERO = (_U(ord(c)) for c in "-.eE0")
_WORD_POWERS = np.array([10**k for k in range(8)], dtype=np.uint64)
_POWERS = np.array([10.0**k for k in range(_MAX_EXACT_POWER + 1)], dtype=np.float64)


def _word_at_py(src: int, i: int, n: int) -> np.uint64:
    """The 8 bytes from ``i`` as a uint64 (the first byte lowest), with zero bytes (not digits)
    for those at or past the end ``n`` of the buffer at address ``src``."""
    if i + 8 <= n:
        return _jit_load_word(src, i)
    word = _ZERO
    for k in range(8):
        if i + k < n:
            word |= _U(_jit_load_byte(src, i + k)) << _U(8 * k)
    return word


def _non_digits_py(word: np.uint64) -> np.uint64:
    """The word with a zero byte for every ASCII digit and a nonzero byte for any other byte.

    A byte b is a digit exactly when its high nibble is 3 and that of b + 6 is 3 too. The
    + 6 carries out of a byte only from a byte >= 0xFA, which is not a digit: the carry lands
    beyond the end of the digit run, where nothing is read.
    """
    tagged = (word & _HIGH_NIBBLES) | (((word + _PLUS_SIX) & _HIGH_NIBBLES) >> _FOUR)
    return tagged ^ _ALL_THREES


def _digits_value_py(word: np.uint64, count: np.uint64) -> np.uint64:
    """The integer that the word's first ``count`` (1 to 8) bytes, all digits, write.

    The digits are moved to the word's high end (the bytes shifted in are zeros, leading
    zeros of the number); then pairs, quadruples and the whole are summed by three
    multiplications (simdjson's ``parse_eight_digits_unrolled``). Subtracting '0' from the
    bytes after the digits may borrow, but only upwards, into bytes that the shift drops.
    """
    value = (word - _ASCII_ZEROS) << (_EIGHT * (_EIGHT - count))
    value = value * _TEN + (value >> _EIGHT)
    high = (value & _EVERY_FOURTH_BYTE) * _PAIRS_HIGH
    low = ((value >> _SIXTEEN) & _EVERY_FOURTH_BYTE) * _PAIRS_LOW
    return (high + low) >> _THIRTY_TWO


def _common_number_py(src: int, i: int, n: int) -> tuple[Any, float]:
    """(one past the number, its value) for the common number at ``i``, read a word at a time;
    (-1, 0.0) for anything else, which the general reader then reads or refuses.

    The common number: an optional '-', 1 to 7 integer digits without a leading zero, then '.'
    and 1 to 7 decimals, or an end (no exponent). Its value is the general reader's, bit for
    bit: the same mantissa (at most 14 digits, so exact) over the same power of ten.
    """
    first_word = _jit_word_at(src, i, n)
    negative = (first_word & _LOW_BYTE) == _MINUS
    sign = _EIGHT if negative else _ZERO
    # The 8 bytes after the sign: the sign byte shifted out, the next word's first shifted in
    # (two shifts: a shift by 64 bits would be undefined).
    next_word = _jit_word_at(src, i + 8, n)
    word = (first_word >> sign) | ((next_word << (_FIFTY_SIX - sign)) << _EIGHT)
    others = _jit_non_digits(word)
    if others == _ZERO:
        return -1, 0.0  # 8 digits or more
    digits = _jit_trailing_zeros(others) >> _THREE
    if digits == _ZERO or (digits > _ONE and (word & _LOW_BYTE) == _DIGIT_ZERO):
        return -1, 0.0  # no digit, or a leading zero
    first = i + 1 if negative else i
    after = _EIGHT * digits
    follower = (word >> after) & _LOW_BYTE
    if follower == _DOT:
        # Most numbers fit the word: their digits without the '.', then their end.
        below = (_ONE << after) - _ONE
        merged = (word & below) | ((word >> _EIGHT) & ~below)
        merged_others = (others & below) | ((others >> _EIGHT) & ~below) | _LAST_BYTE
        total = _jit_trailing_zeros(merged_others) >> _THREE
        end = (merged >> (_EIGHT * total)) & _LOW_BYTE
        # total == 7: the end lies beyond the word, unseen
        if digits < total < _SEVEN and end != _LOWER_E and end != _UPPER_E:
            mantissa = _jit_digits_value(merged, total)
            value = float(np.int64(mantissa)) / _POWERS[total - digits]
            return first + np.int64(total) + 1, -value if negative else value  # -0.0 too
        # Longer ones: the decimals' own word.
        point = first + np.int64(digits)
        fraction = _jit_word_at(src, point + 1, n)
        fraction_others = _jit_non_digits(fraction)
        if fraction_others == _ZERO:
            return -1, 0.0  # 8 decimals or more
        decimals = _jit_trailing_zeros(fraction_others) >> _THREE
        end = (fraction >> (_EIGHT * decimals)) & _LOW_BYTE
        if decimals == _ZERO or end in (_LOWER_E, _UPPER_E):
            return -1, 0.0  # "1." or an exponent
        mantissa = _jit_digits_value(word, digits) * _WORD_POWERS[decimals]
        mantissa += _jit_digits_value(fraction, decimals)
        value = float(np.int64(mantissa)) / _POWERS[decimals]
        return point + 1 + np.int64(decimals), -value if negative else value
    if follower in (_LOWER_E, _UPPER_E):
        return -1, 0.0
    # An integer literal; "-0" is the integer 0 for orjson and json, so +0.0.
    whole = _jit_digits_value(word, digits)
    value = float(np.int64(whole))
    return first + np.int64(digits), -value if negative and whole != _ZERO else value


def _space_end_py(src: int, i: int, n: int) -> int:
    """The first index at or after ``i`` whose byte is not JSON whitespace (space, tab,
    newline, carriage return), or ``n``. Every byte of the array's own syntax is above 32, so
    a byte of compact JSON fails on the first comparison."""
    while i < n:
        byte = _jit_load_byte(src, i)
        if byte > 32 or not (byte == 32 or byte == 9 or byte == 10 or byte == 13):
            break
        i += 1
    return i


def _any_number_py(src: int, i: int, n: int) -> tuple[int, int, float]:
    """(status, one past the number, value) for any JSON number at ``i``, a byte at a time;
    status 0 = read, 1 = outside the fast path (the value is NaN; the caller has it converted
    by ``float()``), else the scan's failure status."""
    token = i
    negative = False
    if i < n and _jit_load_byte(src, i) == 45:  # '-'
        negative = True
        i += 1
    if i >= n or not 48 <= _jit_load_byte(src, i) <= 57:
        return 4, 0, 0.0
    mantissa = 0
    exact = True
    if _jit_load_byte(src, i) == 48:  # a leading zero stands alone
        i += 1
        if i < n and 48 <= _jit_load_byte(src, i) <= 57:
            return 5, 0, 0.0
    else:
        while i < n and 48 <= _jit_load_byte(src, i) <= 57:
            if mantissa <= _MAX_EXACT_MANTISSA:
                mantissa = mantissa * 10 + (_jit_load_byte(src, i) - 48)
            else:
                exact = False
            i += 1
    integer = i >= n or _jit_load_byte(src, i) not in (46, 101, 69)  # '.' 'e' 'E'
    if integer and i - token > 18 + negative:
        # An integer literal of 19+ digits: orjson and numpy read integers beyond 64 bits
        # differently from floats; the general path decides.
        return 15, 0, 0.0
    exponent = 0
    if i < n and _jit_load_byte(src, i) == 46:  # '.'
        i += 1
        if i >= n or not 48 <= _jit_load_byte(src, i) <= 57:
            return 6, 0, 0.0
        while i < n and 48 <= _jit_load_byte(src, i) <= 57:
            if mantissa <= _MAX_EXACT_MANTISSA:
                mantissa = mantissa * 10 + (_jit_load_byte(src, i) - 48)
                exponent -= 1
            else:
                exact = False
            i += 1
    if i < n and _jit_load_byte(src, i) in (101, 69):  # 'e' 'E'
        i += 1
        exponent_negative = False
        if i < n and _jit_load_byte(src, i) in (43, 45):  # '+' '-'
            exponent_negative = _jit_load_byte(src, i) == 45
            i += 1
        if i >= n or not 48 <= _jit_load_byte(src, i) <= 57:
            return 7, 0, 0.0
        written = 0
        while i < n and 48 <= _jit_load_byte(src, i) <= 57:
            if written < _EXPONENT_CAP:
                written = written * 10 + (_jit_load_byte(src, i) - 48)
            i += 1
        exponent += -written if exponent_negative else written
    status = 0
    if mantissa == 0 and exact:
        value = 0.0
    elif (
        exact
        and mantissa <= _MAX_EXACT_MANTISSA
        and -_MAX_EXACT_POWER <= exponent <= _MAX_EXACT_POWER
    ):
        if exponent >= 0:
            value = float(mantissa) * _POWERS[exponent]
        else:
            value = float(mantissa) / _POWERS[-exponent]
    else:
        value = np.nan
        status = 1
    # "-0" is the integer 0 for orjson and json (so +0.0); "-0.0" is negative zero.
    return status, i, -value if negative and not (integer and value == 0.0) else value


def _scan_py(
    buf: NDArray[np.uint8],
    start: int,
    values: NDArray[np.float64],
    slow: NDArray[np.int64],
) -> tuple[int, int, int, int]:
    """(status, end, n_values, n_slow); status 0 = a regular array, else the scan failed.

    ``slow`` receives (index in ``values``, start, stop byte offsets) of each number left to
    ``float()``. ``end`` is one past the closing bracket of the array.

    Bytes are read through the buffer's address, after the bounds checks written here:
    numba's indexing would also test every index for a negative one, and an inlined callee
    that took the array would count references to it on every call.
    """
    n = buf.size
    src = _jit_address(buf)
    capacity = values.size
    i = start
    count = 0
    n_slow = 0
    # Whitespace is skipped between any two tokens.
    if i >= n or _jit_load_byte(src, i) != 91:  # '['
        return 1, 0, 0, 0
    i += 1
    while True:
        i = _jit_space_end(src, i, n)
        if i >= n or _jit_load_byte(src, i) != 91:
            return 2, 0, 0, 0
        i += 1
        for joint in range(N_JOINTS):
            i = _jit_space_end(src, i, n)
            if i >= n or _jit_load_byte(src, i) != 91:
                return 3, 0, 0, 0
            i += 1
            for coordinate in range(3):
                i = _jit_space_end(src, i, n)
                if count >= capacity:
                    return 14, 0, 0, 0
                stop, value = _jit_common_number(src, i, n)
                if stop < 0:
                    status, stop, value = _jit_any_number(src, i, n)
                    if status == 1:
                        if 3 * n_slow + 3 <= slow.size:
                            slow[3 * n_slow] = count
                            slow[3 * n_slow + 1] = i
                            slow[3 * n_slow + 2] = stop
                        n_slow += 1
                    elif status != 0:
                        return status, 0, 0, 0
                values[count] = value
                count += 1
                i = stop
                i = _jit_space_end(src, i, n)
                if coordinate < 2:
                    if i >= n or _jit_load_byte(src, i) != 44:  # ','
                        return 8, 0, 0, 0
                    i += 1
            if i >= n or _jit_load_byte(src, i) != 93:  # ']'
                return 9, 0, 0, 0
            i += 1
            i = _jit_space_end(src, i, n)
            if joint < N_JOINTS - 1:
                if i >= n or _jit_load_byte(src, i) != 44:
                    return 10, 0, 0, 0
                i += 1
        if i >= n or _jit_load_byte(src, i) != 93:
            return 11, 0, 0, 0
        i += 1
        i = _jit_space_end(src, i, n)
        if i < n and _jit_load_byte(src, i) == 44:
            i += 1
            continue
        if i < n and _jit_load_byte(src, i) == 93:
            return 0, i + 1, count, n_slow
        return 12, 0, 0, 0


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
    global _compiled, _jit_address, _jit_load_byte, _jit_load_word, _jit_trailing_zeros
    global _jit_word_at, _jit_non_digits, _jit_digits_value, _jit_space_end
    global _jit_common_number, _jit_any_number
    if _compiled is not None:
        return _compiled
    with _build_lock:  # the callees are globals that the kernel reads when it compiles
        if _compiled is not None:
            return _compiled
        _jit_address, _jit_load_byte, _jit_load_word, _jit_trailing_zeros = _intrinsics()

        # Inlined: a call per byte or number would cost more than the work.
        def inlined(function: Any) -> Any:
            return njit_kernel(function, inline="always")

        _jit_word_at = inlined(_word_at_py)
        _jit_non_digits = inlined(_non_digits_py)
        _jit_digits_value = inlined(_digits_value_py)
        _jit_space_end = inlined(_space_end_py)
        _jit_common_number = inlined(_common_number_py)
        _jit_any_number = inlined(_any_number_py)
        _compiled = njit_kernel(_scan_py, nogil=True)  # bound last: the flag that all are ready
    return _compiled


def _intrinsics() -> tuple[Any, Any, Any, Any]:
    """numba intrinsics for what numba has no words for: ``address(array)``, the address of an
    array's first element; ``load_byte(address, i)`` and ``load_word(address, i)``, the byte at
    ``address + i`` and the 8 bytes from there as a uint64, the first byte lowest (an unaligned
    load; x86-64 and arm64 are little-endian), with no bounds checks: the callers check; and
    ``trailing_zeros(x)`` of a nonzero uint64 (one ``tzcnt`` instruction)."""
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    byte_type, word_type = ir.IntType(8), ir.IntType(64)

    @intrinsic
    def address(typing_context: Any, array: Any) -> Any:
        if not isinstance(array, types.Array):
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            proxy = cgutils.create_struct_proxy(signature.args[0])(context, builder, args[0])
            return builder.ptrtoint(proxy.data, word_type)

        return types.uint64(array), codegen

    def pointer(context: Any, builder: Any, signature: Any, args: Any, to: Any) -> Any:
        offset = context.cast(builder, args[1], signature.args[1], types.uint64)
        return builder.inttoptr(builder.add(args[0], offset), to.as_pointer())

    @intrinsic
    def load_byte(typing_context: Any, base: Any, offset: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            loaded = builder.load(pointer(context, builder, signature, args, byte_type))
            return builder.zext(loaded, word_type)

        return types.int64(base, offset), codegen

    @intrinsic
    def load_word(typing_context: Any, base: Any, offset: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.load(pointer(context, builder, signature, args, word_type), align=1)

        return types.uint64(base, offset), codegen

    @intrinsic
    def trailing_zeros(typing_context: Any, word: Any) -> Any:
        if word != types.uint64:
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.cttz(args[0], ir.Constant(ir.IntType(1), 1))  # 1: never zero here

        return types.uint64(word), codegen

    return address, load_byte, load_word, trailing_zeros


def scan_joints(body: bytes, start: int) -> ScannedJoints | None:
    """Read the T x 16 x 3 array of JSON numbers that starts at ``body[start]`` (a ``[``).

    Returns None when the bytes there are not such an array (the caller then parses the body
    in general and reports what is wrong); never raises for malformed input.
    """
    # A frame takes at least _MIN_FRAME_BYTES, which bounds the numbers the array can hold.
    capacity = ((len(body) - start) // _MIN_FRAME_BYTES + 1) * N_JOINTS * 3
    values, slow, shared = _scratch(capacity)
    buf = np.frombuffer(body, dtype=np.uint8)
    status, end, count, n_slow = _kernel()(buf, start, values, slow)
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
