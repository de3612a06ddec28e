"""Joint arrays in the canonical 16-joint layout: .npy, .json and .csv, read and written.

Formats (T frames; joints in the order of ``JOINT_NAMES`` unless said otherwise; y up):

* ``.npy``: a float array of shape (T, 16, 3) or (T, 48). A .npy file holds no frame rate: pass
  ``fps=``; without it the default ``DEFAULT_FPS`` (30) is used and the gait's metadata says so
  (``"fps_rule": "default 30 fps (none given)"``).
* ``.json``: ``{"fps": number, "joints": [[[x, y, z] x 16] x T]}`` with optional
  ``"joint_names"`` (the 16 canonical names in the order the file uses) and ``"units"`` (``m``,
  ``cm``, ``mm``, ``in``, ``ft`` or metres per unit). The body of ``POST /classify`` has this form.
* ``.csv``: T rows of 48 numbers (x, y, z of each joint in turn). Optional comment lines
  ``# fps=30`` and ``# units=cm`` before the data; an optional header row of the 48 names
  ``root_x, root_y, root_z, spine_x, ...`` in any order (columns are reordered by it). Without
  an fps comment or ``fps=`` the default 30 applies, as for .npy.

Units: ``units="auto"`` means the file's declared units (JSON ``"units"``, CSV ``# units=``) or
else metres, because these arrays are defined to be in metres; no height-based guessing here.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.gait.gait import JOINT_NAMES, N_JOINTS, Gait, GaitValidationError
from service.core.gait.units import UnitChoice, resolve_units

__all__ = [
    "ARRAY_SUFFIXES",
    "CSV_COLUMNS",
    "DEFAULT_FPS",
    "JointArrayError",
    "gait_from_json_obj",
    "gait_to_json_obj",
    "read_joint_array",
    "write_joint_array",
]

DEFAULT_FPS = 30.0
ARRAY_SUFFIXES = (".npy", ".json", ".csv")
CSV_COLUMNS: tuple[str, ...] = tuple(f"{joint}_{axis}" for joint in JOINT_NAMES for axis in "xyz")


class JointArrayError(GaitValidationError):
    """A joint-array file or object is malformed; the message names what and what is allowed."""


def _units_choice(declared: Any, units: str | float) -> UnitChoice:
    explicit = resolve_units(units)
    if explicit is not None:
        return explicit
    if declared is None:
        return UnitChoice(1.0, "joint array: metres by definition (no units declared)")
    from_file = resolve_units(declared)
    if from_file is None:
        raise JointArrayError(
            f'units in the file is {declared!r}; "auto" is not allowed there: give m, cm, mm, in, '
            "ft or a number of metres per unit"
        )
    return UnitChoice(from_file.metres_per_unit, f"declared in the file: {declared}")


def _fps_and_rule(declared: Any, fps: float | None) -> tuple[float, str]:
    if fps is not None:
        return fps, "given"
    if declared is not None:
        return declared, "declared in the file"
    return DEFAULT_FPS, f"default {DEFAULT_FPS:g} fps (none given)"


def _make_gait(
    frames: Any,
    fps: Any,
    fps_rule: str,
    units: UnitChoice,
    source: str,
    extra: Mapping[str, Any] | None = None,
) -> Gait:
    array = np.asarray(frames, dtype=np.float64) if not isinstance(frames, np.ndarray) else frames
    if array.ndim == 2 and array.shape[1] == 3 * N_JOINTS:
        array = array.reshape(array.shape[0], N_JOINTS, 3)
    array = array * units.metres_per_unit if units.metres_per_unit != 1.0 else array
    metadata = {
        "skeleton": "canonical",
        "metres_per_unit": units.metres_per_unit,
        "unit_rule": units.rule,
        "source_frames": int(array.shape[0]) if array.ndim >= 1 else 0,
        "fps_rule": fps_rule,
        **(extra or {}),
    }
    return Gait(frames=array, fps=fps, source=source, metadata=metadata)


def gait_from_json_obj(
    obj: Any, *, units: str | float = "auto", fps: float | None = None, source: str = ""
) -> Gait:
    """A gait from a decoded JSON object ``{"fps": ..., "joints": ...}`` (see module docstring).

    Raises
    ------
    JointArrayError
        For a non-object, missing keys, bad ``joint_names`` or ``units``.
    GaitValidationError
        For frames of the wrong shape, non-finite numbers or an fps out of range.
    """
    if not isinstance(obj, Mapping):
        raise JointArrayError(
            f"gait JSON is a {type(obj).__name__}; expected an object with fps and joints"
        )
    unknown = sorted(set(obj) - {"fps", "joints", "joint_names", "units"})
    if unknown:
        raise JointArrayError(
            f"gait JSON has unknown keys {unknown}; allowed: fps, joints, joint_names, units"
        )
    if "joints" not in obj:
        raise JointArrayError("gait JSON has no 'joints'; expected [[[x, y, z] x 16] x frames]")
    if fps is None and "fps" not in obj:
        raise JointArrayError("gait JSON has no 'fps'; expected a number of frames per second")
    frames = obj["joints"]
    try:
        array = np.asarray(frames, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise JointArrayError(
            f"joints could not be read as numbers ({exc}); expected (frames, 16, 3) numbers"
        ) from exc
    names = obj.get("joint_names")
    if names is not None:
        array = _reorder(array, names)
    fps_value, rule = _fps_and_rule(obj.get("fps"), fps)
    return _make_gait(array, fps_value, rule, _units_choice(obj.get("units"), units), source)


def _reorder(array: NDArray[np.float64], names: Any) -> NDArray[np.float64]:
    if (
        not isinstance(names, list | tuple)
        or len(names) != N_JOINTS
        or sorted(map(str, names)) != sorted(JOINT_NAMES)
    ):
        raise JointArrayError(
            f"joint_names is {names!r}; expected the 16 canonical names {list(JOINT_NAMES)} "
            "in the order the joints are given"
        )
    if array.ndim != 3 or array.shape[1] != N_JOINTS:
        raise JointArrayError(f"joints has shape {array.shape}; expected (frames, 16, 3)")
    order = [list(names).index(name) for name in JOINT_NAMES]
    return array[:, order]


def gait_to_json_obj(gait: Gait) -> dict[str, Any]:
    """The JSON form of a gait, metres, canonical order: ``{"fps", "joints"}``."""
    return {"fps": gait.fps, "joints": gait.frames.tolist()}


def read_joint_array(
    path: str | Path, *, units: str | float = "auto", fps: float | None = None
) -> Gait:
    """Read a .npy, .json or .csv joint array (see the module docstring for the formats).

    Parameters
    ----------
    path : path
        The file; its suffix decides the format.
    units : str or float
        ``"auto"`` (declared or metres), a unit name or metres per unit.
    fps : float, optional
        Frame rate; overrides a declared one; required in effect for .npy (else 30).

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    JointArrayError, GaitValidationError
        For a malformed file.
    """
    file = Path(path)
    suffix = file.suffix.lower()
    if suffix not in ARRAY_SUFFIXES:
        raise JointArrayError(
            f"{file}: suffix {file.suffix!r} is not a joint array; expected one of {ARRAY_SUFFIXES}"
        )
    if not file.is_file():
        raise FileNotFoundError(f"{file}: no such file")
    source = str(file)
    try:
        if suffix == ".npy":
            try:
                array = np.load(file, allow_pickle=False)
            except ValueError as exc:
                raise JointArrayError(f"not a numeric .npy array ({exc})") from exc
            if array.dtype.kind not in "biuf":
                raise JointArrayError(f"array has dtype {array.dtype}; expected numbers")
            if not (array.ndim == 3 and array.shape[1:] == (N_JOINTS, 3)) and not (
                array.ndim == 2 and array.shape[1] == 3 * N_JOINTS
            ):
                raise JointArrayError(
                    f"array has shape {array.shape}; expected (frames, 16, 3) or (frames, 48)"
                )
            fps_value, rule = _fps_and_rule(None, fps)
            return _make_gait(
                array.astype(np.float64), fps_value, rule, _units_choice(None, units), source
            )
        if suffix == ".json":
            try:
                obj = json.loads(file.read_text(encoding="utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise JointArrayError(f"not valid JSON ({exc})") from exc
            return gait_from_json_obj(obj, units=units, fps=fps, source=source)
        return _read_csv(file.read_text(encoding="utf-8"), units=units, fps=fps, source=source)
    except GaitValidationError as exc:
        raise type(exc)(f"{file}: {exc}") from exc


def _read_csv(text: str, *, units: str | float, fps: float | None, source: str) -> Gait:
    declared: dict[str, str] = {}
    rows: list[list[str]] = []
    header: list[str] | None = None
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            for item in line[1:].replace(",", " ").split():
                key, sep, value = item.partition("=")
                if not sep or key.strip().lower() not in {"fps", "units"}:
                    raise JointArrayError(
                        f"line {number}: comment {line!r}; expected '# fps=NUMBER' or "
                        "'# units=m|cm|mm|in|ft|FACTOR'"
                    )
                declared[key.strip().lower()] = value.strip()
            continue
        cells = next(csv.reader(io.StringIO(line)))
        cells = [cell.strip() for cell in cells]
        if len(cells) != 3 * N_JOINTS:
            raise JointArrayError(
                f"line {number} has {len(cells)} columns; expected {3 * N_JOINTS} "
                "(x, y, z of each of the 16 joints)"
            )
        if header is None and not rows and not _is_number(cells[0]):
            if sorted(cells) != sorted(CSV_COLUMNS):
                raise JointArrayError(
                    f"line {number} is a header {cells[:4]}...; expected the 48 names "
                    f"{', '.join(CSV_COLUMNS[:4])}, ... (joint_axis, in any order) or no header"
                )
            header = cells
            continue
        for cell in cells:
            if not _is_number(cell):
                raise JointArrayError(f"line {number}: {cell!r} is not a number")
        rows.append(cells)
    array = np.array(rows, dtype=np.float64).reshape(len(rows), 3 * N_JOINTS)
    if header is not None:
        array = array[:, [header.index(name) for name in CSV_COLUMNS]]
    declared_fps: float | None = None
    if "fps" in declared:
        if not _is_number(declared["fps"]):
            raise JointArrayError(f"# fps={declared['fps']!r}; expected a number")
        declared_fps = float(declared["fps"])
    fps_value, rule = _fps_and_rule(declared_fps, fps)
    return _make_gait(array, fps_value, rule, _units_choice(declared.get("units"), units), source)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def write_joint_array(gait: Gait, path: str | Path) -> Path:
    """Write a gait as .npy (frames only), .json or .csv (with ``# fps=`` and a header).

    Returns the path written. The .npy form drops the frame rate (see the module docstring).
    """
    file = Path(path)
    suffix = file.suffix.lower()
    if suffix == ".npy":
        np.save(file, np.asarray(gait.frames))
    elif suffix == ".json":
        file.write_text(json.dumps(gait_to_json_obj(gait)), encoding="utf-8")
    elif suffix == ".csv":
        buffer = io.StringIO()
        buffer.write(f"# fps={gait.fps!r}\n")
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        writer.writerows(gait.frames.reshape(gait.n_frames, -1).tolist())
        file.write_text(buffer.getvalue(), encoding="utf-8")
    else:
        raise JointArrayError(
            f"{file}: cannot write suffix {file.suffix!r}; expected one of {ARRAY_SUFFIXES}"
        )
    return file
