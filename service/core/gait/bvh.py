"""BVH motion capture: a parser and our own vectorised forward kinematics.

The hierarchy is read line by line (it is small); the MOTION block, which holds nearly all of a
file's bytes (a 100STYLE take is ~5,000 frames x 69 numbers), is read by numpy in one call.
End Sites become joints of their own named ``"<parent>:end_site"`` so that a mapping can address
them (the PyMO skeleton's head is its Head End Site).
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.gait.gait import GaitValidationError

__all__ = [
    "END_SITE_SUFFIX",
    "POSITION_CHANNELS",
    "ROTATION_CHANNELS",
    "BvhJoint",
    "BvhMotion",
    "BvhParseError",
    "axis_rotations",
    "nominal_fps",
    "parse_bvh",
    "read_bvh",
]

END_SITE_SUFFIX = ":end_site"
POSITION_CHANNELS: dict[str, int] = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
ROTATION_CHANNELS: dict[str, int] = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}


class BvhParseError(GaitValidationError):
    """A BVH file is malformed; the message gives the line number and what was expected."""


@dataclass(frozen=True)
class BvhJoint:
    """One joint of a BVH hierarchy (End Sites included, with no channels).

    ``parent`` is the index of the parent joint in ``BvhMotion.joints`` (-1 for the root),
    ``offset`` the OFFSET in the parent's frame, ``channels`` the channel names in file order and
    ``first_column`` the column of the first channel in the MOTION block.
    """

    name: str
    parent: int
    offset: tuple[float, float, float]
    channels: tuple[str, ...]
    first_column: int
    is_end_site: bool = False


@dataclass(frozen=True, eq=False)
class BvhMotion:
    """A parsed BVH file: the joints (parents before children), the frame time and the motion.

    ``motion`` has shape (frames, channels) in the units and degrees of the file.
    """

    joints: tuple[BvhJoint, ...]
    frame_time: float
    motion: NDArray[np.float64]

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        """The capture rate, ``1 / frame_time``, snapped to a whole number when that is within
        the precision the file writes ``Frame Time`` with (see ``nominal_fps``)."""
        return nominal_fps(self.frame_time)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(joint.name for joint in self.joints)

    @property
    def parents(self) -> tuple[int, ...]:
        return tuple(joint.parent for joint in self.joints)

    def index(self, name: str) -> int:
        """The position of joint ``name`` in ``joints``; KeyError naming the known joints."""
        for i, joint in enumerate(self.joints):
            if joint.name == name:
                return i
        raise KeyError(f"no joint named {name!r}; the skeleton has {list(self.joint_names)}")

    def ancestors(self, index: int) -> list[int]:
        """Indices from the root down to ``index``, both included."""
        chain = []
        while index >= 0:
            chain.append(index)
            index = self.joints[index].parent
        return chain[::-1]

    def rest_positions(self) -> NDArray[np.float64]:
        """World positions (J, 3) of the rest pose: every rotation zero, every offset as written.

        Position channels are ignored here; the rest pose is the hierarchy alone.
        """
        positions = np.zeros((len(self.joints), 3))
        for i, joint in enumerate(self.joints):
            base = positions[joint.parent] if joint.parent >= 0 else np.zeros(3)
            positions[i] = base + np.asarray(joint.offset)
        return positions

    def world_positions(
        self,
        joints: Iterable[str] | None = None,
        *,
        frames: slice | Sequence[int] | NDArray[np.intp] | None = None,
    ) -> NDArray[np.float64]:
        """World positions by forward kinematics, shape (frames, len(joints), 3), file units.

        Parameters
        ----------
        joints : iterable of str, optional
            Joint names (End Sites as ``"<parent>:end_site"``); all joints when omitted. Only
            the ancestors of the requested joints are computed.
        frames : slice or sequence of int, optional
            A subset of frames (all when omitted).

        Notes
        -----
        Standard BVH kinematics, vectorised over frames. A joint's local rotation is the
        product of its rotation channels in the order they are listed,
        ``R_local = R_c1 @ R_c2 @ R_c3`` (intrinsic rotations, angles in degrees). Its local
        translation is its OFFSET, except that each position channel it has replaces the
        matching component of the offset (the Bandai Namco files carry position channels on
        every joint). Then ``R_world = R_world(parent) @ R_local`` and
        ``p_world = p_world(parent) + R_world(parent) @ t_local``.
        """
        names = self.joint_names if joints is None else tuple(joints)
        wanted = [self.index(name) for name in names]
        motion = self.motion if frames is None else self.motion[frames]
        n_frames = motion.shape[0]
        needed = sorted({i for w in wanted for i in self.ancestors(w)})
        rotations: dict[int, NDArray[np.float64]] = {}
        positions: dict[int, NDArray[np.float64]] = {}
        for i in needed:
            joint = self.joints[i]
            translation = np.empty((n_frames, 3))
            translation[:] = joint.offset
            local_rotation: NDArray[np.float64] | None = None
            for k, channel in enumerate(joint.channels):
                column = motion[:, joint.first_column + k]
                if channel in POSITION_CHANNELS:
                    translation[:, POSITION_CHANNELS[channel]] = column
                else:
                    step = axis_rotations(ROTATION_CHANNELS[channel], column)
                    local_rotation = step if local_rotation is None else local_rotation @ step
            if joint.parent < 0:
                positions[i] = translation
                world_rotation = local_rotation
            else:
                parent_rotation = rotations[joint.parent]
                positions[i] = positions[joint.parent] + np.einsum(
                    "fij,fj->fi", parent_rotation, translation
                )
                world_rotation = (
                    parent_rotation if local_rotation is None else parent_rotation @ local_rotation
                )
            if world_rotation is None:
                world_rotation = np.broadcast_to(np.eye(3), (n_frames, 3, 3))
            rotations[i] = world_rotation
        if not wanted:
            return np.zeros((n_frames, 0, 3))
        return np.stack([positions[i] for i in wanted], axis=1)


def nominal_fps(frame_time: float, *, tolerance: float = 1e-4) -> float:
    """Frames per second from a BVH ``Frame Time``, snapped to an integer rate when close.

    Notes
    -----
    Exporters print the frame time with about six significant digits, so a 60 fps take says
    ``0.016667`` (59.9988 fps) and a 120 fps take ``.0083333`` (120.0005 fps). When
    ``|1/frame_time - round(1/frame_time)| <= tolerance * 1/frame_time`` (1e-4: well above the
    rounding of six digits, well below any real difference between capture rates) the integer
    rate is returned; otherwise ``1 / frame_time`` as it is.
    """
    exact = 1.0 / frame_time
    whole = float(round(exact))
    return whole if whole > 0 and abs(exact - whole) <= tolerance * exact else exact


def axis_rotations(axis: int, degrees: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (F, 3, 3) about axis 0 (x), 1 (y) or 2 (z) by ``degrees`` (F,).

    Notes
    -----
    Right-handed, counter-clockwise for positive angles looking down the axis, e.g. about x:
    ``[[1, 0, 0], [0, c, -s], [0, s, c]]``.
    """
    radians = np.deg2rad(degrees)
    c, s = np.cos(radians), np.sin(radians)
    out = np.zeros((degrees.shape[0], 3, 3))
    a, b = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, a, a] = c
    out[:, a, b] = -s
    out[:, b, a] = s
    out[:, b, b] = c
    return out


def read_bvh(path: str | Path) -> BvhMotion:
    """Read and parse a BVH file (any line endings, tabs or spaces)."""
    # utf-8-sig drops a byte-order mark, which some Windows exporters write.
    text = Path(path).read_text(encoding="utf-8-sig", errors="replace")
    try:
        return parse_bvh(text)
    except BvhParseError as exc:
        raise BvhParseError(f"{path}: {exc}") from exc


class _Tokens:
    """The HIERARCHY section as a stream of (1-based line number, token).

    Token-based, so ``{ OFFSET 0 1 0`` on one line parses like the usual one-item-per-line
    layout; names (``JOINT Bip01 L Thigh``) and channel lists are read to the end of their line.
    """

    def __init__(self, lines: list[str]) -> None:
        self.items = [(n, token) for n, line in enumerate(lines, start=1) for token in line.split()]
        self.position = 0
        self.last_line = len(lines)

    def peek(self) -> tuple[int, str] | None:
        return self.items[self.position] if self.position < len(self.items) else None

    def take(self, expected: str) -> tuple[int, str]:
        item = self.peek()
        if item is None:
            raise BvhParseError(f"the hierarchy ends at line {self.last_line}; expected {expected}")
        self.position += 1
        return item

    def expect(self, word: str, context: str) -> int:
        number, token = self.take(f"{word!r} {context}")
        if token != word:
            raise BvhParseError(f"line {number}: found {token!r}; expected {word!r} {context}")
        return number

    def rest_of_line(self, number: int) -> list[str]:
        """Tokens left on line ``number``, stopping before a ``{``."""
        out = []
        while (item := self.peek()) is not None and item[0] == number and item[1] != "{":
            out.append(item[1])
            self.position += 1
        return out


def parse_bvh(text: str) -> BvhMotion:
    """Parse BVH text into joints and a (frames, channels) motion array.

    Parameters
    ----------
    text : str
        The whole file. Tabs or spaces, LF or CRLF, ``Frame Time: .0083333`` all accepted.

    Returns
    -------
    BvhMotion

    Raises
    ------
    BvhParseError
        With the line number and what was expected: a missing brace or keyword, an unknown
        channel name, a channel count that disagrees with the names, a MOTION block with fewer
        or more frames than declared, a frame line with the wrong number of values, or a
        non-numeric or non-finite value.
    """
    lines = text.removeprefix("\ufeff").splitlines()
    motion_line = next((i for i, line in enumerate(lines) if line.strip() == "MOTION"), None)
    if motion_line is None:
        raise BvhParseError('no line "MOTION" found; expected a HIERARCHY and a MOTION section')
    tokens = _Tokens(lines[:motion_line])
    tokens.expect("HIERARCHY", "at the start of the file")
    number = tokens.expect("ROOT", "after HIERARCHY")
    joints: list[BvhJoint] = []
    _parse_joint(tokens, joints, _joint_name(tokens, number, "ROOT"), -1, number)
    leftover = tokens.peek()
    if leftover is not None:
        what = (
            "a second ROOT (only one hierarchy is supported)"
            if leftover[1] == "ROOT"
            else (f"{leftover[1]!r}")
        )
        raise BvhParseError(
            f'line {leftover[0]}: found {what} after the hierarchy; expected "MOTION"'
        )
    reader = _Lines(lines, motion_line + 1)
    n_frames = _header_number(reader, "Frames:", int)
    frame_time = _header_number(reader, "Frame Time:", float)
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise BvhParseError(f"Frame Time is {frame_time!r}; expected a positive number of seconds")
    n_channels = sum(len(joint.channels) for joint in joints)
    motion = _parse_motion(lines, reader.position, n_frames, n_channels)
    motion.setflags(write=False)
    return BvhMotion(joints=tuple(joints), frame_time=float(frame_time), motion=motion)


def _joint_name(tokens: _Tokens, number: int, keyword: str) -> str:
    words = tokens.rest_of_line(number)
    if not words:
        raise BvhParseError(f"line {number}: {keyword} without a name; expected {keyword} <name>")
    return " ".join(words)


def _parse_joint(
    tokens: _Tokens, joints: list[BvhJoint], name: str, parent: int, name_line: int
) -> None:
    tokens.expect("{", f"opening joint {name!r} (line {name_line})")
    offset = _parse_offset(tokens, name)
    number = tokens.expect("CHANNELS", f"after the OFFSET of joint {name!r}")
    channels = _parse_channels(number, tokens.rest_of_line(number), name)
    first_column = sum(len(joint.channels) for joint in joints)
    index = len(joints)
    joints.append(BvhJoint(name, parent, offset, channels, first_column))
    end_sites = 0
    while True:
        number, keyword = tokens.take(f'"JOINT", "End Site" or "}}" inside joint {name!r}')
        if keyword == "JOINT":
            _parse_joint(tokens, joints, _joint_name(tokens, number, "JOINT"), index, number)
        elif keyword == "End":
            tokens.expect("Site", 'after "End"')
            end_sites += 1
            site = name + END_SITE_SUFFIX + ("" if end_sites == 1 else str(end_sites))
            tokens.expect("{", f"opening the End Site of {name!r}")
            site_offset = _parse_offset(tokens, site)
            tokens.expect("}", f"closing the End Site of {name!r}")
            joints.append(BvhJoint(site, index, site_offset, (), first_column, True))
        elif keyword == "}":
            return
        else:
            raise BvhParseError(
                f'line {number}: found {keyword!r}; expected "JOINT <name>", '
                f'"End Site" or "}}" inside joint {name!r}'
            )


def _parse_offset(tokens: _Tokens, name: str) -> tuple[float, float, float]:
    tokens.expect("OFFSET", f"for {name!r}")
    values = []
    for axis in "xyz":
        number, token = tokens.take(f"the OFFSET {axis} of {name!r}")
        try:
            value = float(token)
        except ValueError:
            raise BvhParseError(
                f"line {number}: OFFSET {axis} of {name!r} is {token!r}; expected a number"
            ) from None
        if not np.isfinite(value):
            raise BvhParseError(f"line {number}: OFFSET {axis} of {name!r} is {token!r}")
        values.append(value)
    return values[0], values[1], values[2]


def _parse_channels(number: int, words: list[str], name: str) -> tuple[str, ...]:
    try:
        count = int(words[0])
    except (IndexError, ValueError):
        raise BvhParseError(
            f"line {number}: CHANNELS of {name!r} has no count ({' '.join(words)!r}); "
            "expected CHANNELS n <names>"
        ) from None
    names = tuple(words[1:])
    if count != len(names):
        raise BvhParseError(
            f"line {number}: joint {name!r} declares {count} channels but names {len(names)} "
            f"({' '.join(names)})"
        )
    allowed = set(POSITION_CHANNELS) | set(ROTATION_CHANNELS)
    for channel in names:
        if channel not in allowed:
            raise BvhParseError(
                f"line {number}: joint {name!r} has unknown channel {channel!r}; expected one of "
                f"{sorted(allowed)}"
            )
    if len(set(names)) != len(names):
        raise BvhParseError(f"line {number}: joint {name!r} repeats a channel: {' '.join(names)}")
    return names


class _Lines:
    """Non-empty lines from ``start`` as token lists, with 1-based line numbers for messages."""

    def __init__(self, lines: list[str], start: int) -> None:
        self._lines = lines
        self.position = start  # index of the next line to read

    def next(self, expected: str) -> tuple[int, list[str]]:
        while self.position < len(self._lines):
            tokens = self._lines[self.position].split()
            self.position += 1
            if tokens:
                return self.position, tokens
        raise BvhParseError(f"the file ends after line {len(self._lines)}; expected {expected}")


_NUMBER_LINE = {
    "Frames:": re.compile(r"^\s*Frames:\s*(\S+)\s*$"),
    "Frame Time:": re.compile(r"^\s*Frame\s+Time:\s*(\S+)\s*$"),
}


def _header_number(reader: _Lines, label: str, kind: type[int] | type[float]) -> Any:
    number, tokens = reader.next(f'"{label} <number>"')
    match = _NUMBER_LINE[label].match(" ".join(tokens))
    try:
        if match is None:
            raise ValueError
        value = kind(match.group(1))
    except ValueError:
        raise BvhParseError(
            f'line {number}: found {" ".join(tokens)!r}; expected "{label} <number>"'
        ) from None
    if kind is int and value < 0:
        raise BvhParseError(f"line {number}: Frames is {value}; expected a count >= 0")
    return value


def _parse_motion(
    lines: list[str], start: int, n_frames: int, n_channels: int
) -> NDArray[np.float64]:
    """The frame lines after ``Frame Time:`` as a (frames, channels) array, checked."""
    body = lines[start:]
    # Trailing blank lines are common; interior blank lines are not frames either.
    while body and not body[-1].strip():
        body.pop()
    motion: NDArray[np.float64] | None
    if n_channels == 0:
        # A hierarchy without channels has empty frame lines, which cannot be counted.
        return np.zeros((n_frames, 0))
    if not any(line.strip() for line in body):
        motion = np.zeros((0, n_channels))
    else:
        try:
            motion = np.loadtxt(io.StringIO("\n".join(body)), dtype=np.float64, ndmin=2)
        except ValueError:
            motion = None
    if motion is None or motion.shape[1] != n_channels:
        _diagnose_motion(body, start, n_channels)
        raise BvhParseError("the MOTION block could not be read")  # pragma: no cover
    if motion.shape[0] != n_frames:
        last = start + len(body)
        what = "truncated" if motion.shape[0] < n_frames else "longer than declared"
        raise BvhParseError(
            f"MOTION is {what}: Frames: {n_frames} but {motion.shape[0]} frame lines "
            f"(lines {start + 1}-{last}); expected exactly {n_frames}"
        )
    if not np.isfinite(motion).all():
        row = int(np.argwhere(~np.isfinite(motion))[0][0])
        raise BvhParseError(f"frame {row} of MOTION holds a non-finite value; expected numbers")
    return motion


def _diagnose_motion(body: list[str], start: int, n_channels: int) -> None:
    """Find the first bad frame line and raise an error naming it (slow path, errors only)."""
    for k, line in enumerate(body):
        tokens = line.split()
        if not tokens:
            continue
        number = start + k + 1
        if len(tokens) != n_channels:
            raise BvhParseError(
                f"line {number}: a frame line has {len(tokens)} values; expected {n_channels} "
                "(one per channel of the hierarchy)"
            )
        for token in tokens:
            try:
                float(token)
            except ValueError:
                raise BvhParseError(
                    f"line {number}: {token!r} is not a number; expected {n_channels} numbers"
                ) from None
