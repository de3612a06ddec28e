"""Loading gaits from files: BVH motion capture and joint arrays, into metres and 16 joints.

``load_gait`` is the one entry point the commands, the importer and the benchmarks use; it
dispatches by suffix (.bvh, .npy, .json, .csv). ``gait_from_bvh`` does the BVH part for a parsed
file already in memory (an upload, for example).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from service.core.gait.arrays import ARRAY_SUFFIXES, read_joint_array
from service.core.gait.bvh import BvhMotion, read_bvh
from service.core.gait.cleanup import CleanupOptions, apply_cleanup
from service.core.gait.gait import (
    JOINT_INDEX,
    JOINT_NAMES,
    MIN_FRAMES,
    Gait,
    GaitValidationError,
)
from service.core.gait.skeleton import (
    SKELETON_PRESETS,
    SkeletonMappingError,
    auto_joint_map,
    check_joint_map,
    detect_preset,
)
from service.core.gait.units import (
    HUMAN_HEIGHT_RANGE_M,
    UnitChoice,
    detect_units,
    resolve_units,
    standing_height,
)

__all__ = [
    "GAIT_SUFFIXES",
    "UnsupportedGaitFile",
    "expand_gait_paths",
    "gait_from_bvh",
    "load_gait",
]

GAIT_SUFFIXES: tuple[str, ...] = (".bvh", *ARRAY_SUFFIXES)

SkeletonArg = str | Mapping[str, str]


class UnsupportedGaitFile(GaitValidationError):
    """A file whose suffix is not a gait format, or options that do not apply to its format."""


def expand_gait_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Files to load: files as given, folders expanded to their gait files, recursively, sorted.

    A folder contributes every file below it whose suffix is one of ``GAIT_SUFFIXES``
    (case-insensitive), in sorted order; files given explicitly keep the caller's order and are
    not filtered by suffix here (``load_gait`` refuses a wrong one with a clear message).
    Duplicates are dropped, keeping the first.

    Raises
    ------
    FileNotFoundError
        For a path that does not exist.
    """
    out: list[Path] = []
    seen: set[Path] = set()
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            found = sorted(
                p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in GAIT_SUFFIXES
            )
        elif path.exists():
            found = [path]
        else:
            raise FileNotFoundError(f"{path}: no such file or folder")
        for p in found:
            key = p.resolve()
            if key not in seen:
                seen.add(key)
                out.append(p)
    return out


def load_gait(
    path: str | Path,
    *,
    skeleton: SkeletonArg = "auto",
    units: str | float = "auto",
    cleanup: CleanupOptions | None = None,
    fps: float | None = None,
) -> Gait:
    """Load one gait file into canonical 16 joints, metres, y up.

    Parameters
    ----------
    path : path
        A .bvh, .npy, .json or .csv file.
    skeleton : str or mapping
        BVH only: ``"auto"`` (a preset detected by joint names, else ``auto_joint_map``), a
        preset name from ``SKELETON_PRESETS``, a mapping canonical joint -> source joint, or
        the path of a ``.json`` file holding such a mapping (``{"root": "Hips", ...}``, all 16
        joints; End Sites as ``"<joint>:end_site"``), so ``--skeleton mymap.json`` works.
    units : str or float
        ``"auto"``, ``m``, ``cm``, ``mm``, ``in``, ``ft`` or metres per unit. For BVH ``"auto"``
        takes the preset's known unit, else ``detect_units`` (standing height); for joint arrays
        the declared unit or metres (see ``arrays``).
    cleanup : CleanupOptions, optional
        Clean-up steps; none by default.
    fps : float, optional
        Joint arrays only: the frame rate (a BVH carries its own).

    Returns
    -------
    Gait
        ``source`` is the path; ``metadata`` has ``skeleton``, ``metres_per_unit``,
        ``unit_rule``, ``source_frames`` (frames before clean-up), ``joint_map`` (BVH) and
        ``cleanup`` (when asked).

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    GaitValidationError
        Its subclasses ``BvhParseError``, ``SkeletonMappingError``, ``UnitsError``,
        ``JointArrayError`` or ``CleanupError`` for a file that cannot be loaded as asked.
    """
    file = Path(path)
    suffix = file.suffix.lower()
    if suffix not in GAIT_SUFFIXES:
        raise UnsupportedGaitFile(
            f"{file}: unsupported suffix {file.suffix!r}; "
            f"expected one of {', '.join(GAIT_SUFFIXES)}"
        )
    if not file.is_file():
        raise FileNotFoundError(f"{file}: no such file")
    if suffix == ".bvh":
        if fps is not None:
            raise UnsupportedGaitFile(f"{file}: fps is given ({fps!r}) but a BVH file has its own")
        motion = read_bvh(file)
        skeleton = _skeleton_from_file(skeleton)
        try:
            return gait_from_bvh(
                motion, skeleton=skeleton, units=units, cleanup=cleanup, source=str(file)
            )
        except SkeletonMappingError as exc:
            raise type(exc)(f"{file}: {exc}") from exc
    if not (isinstance(skeleton, str) and skeleton.strip().lower() in {"auto", "canonical"}):
        raise UnsupportedGaitFile(
            f"{file}: skeleton {skeleton!r} applies to BVH files; joint arrays are already in "
            "the canonical 16-joint order (use joint_names in JSON or a CSV header to reorder)"
        )
    gait = read_joint_array(file, units=units, fps=fps)
    if cleanup is None or not cleanup.any:
        return gait
    frames, report = apply_cleanup(np.asarray(gait.frames), gait.fps, cleanup)
    return Gait(
        frames=frames,
        fps=gait.fps,
        source=gait.source,
        metadata={**gait.metadata, "cleanup": report},
    )


def gait_from_bvh(
    motion: BvhMotion,
    *,
    skeleton: SkeletonArg = "auto",
    units: str | float = "auto",
    cleanup: CleanupOptions | None = None,
    source: str = "",
) -> Gait:
    """A gait from a parsed BVH: map the joints, run FK, convert to metres, clean up.

    See ``load_gait`` for the parameters. The unit rule recorded in the metadata is one of
    ``"given: cm"``, ``"preset <name>: <unit> (<f> m/unit)"`` or the ``detect_units`` rule. A
    preset's unit is used only while it puts the standing height in the human range
    (``HUMAN_HEIGHT_RANGE_M``); a rescaled export of a known rig (a Bandai take saved in
    metres, say) falls through to ``detect_units``.
    """
    if motion.n_frames < MIN_FRAMES:
        raise GaitValidationError(
            f"{source or 'BVH'}: the motion has {motion.n_frames} frame(s); expected at least "
            f"{MIN_FRAMES}"
        )
    names = motion.joint_names
    preset_name: str
    cgspeed = False
    known_unit: UnitChoice | None = None
    if isinstance(skeleton, str):
        skeleton = skeleton.strip().lower()  # "--skeleton Bandai" means the bandai preset
    if isinstance(skeleton, Mapping):
        joint_map = check_joint_map(skeleton, names)
        preset_name = "custom"
    elif skeleton == "auto" or skeleton in SKELETON_PRESETS:
        preset = detect_preset(names) if skeleton == "auto" else SKELETON_PRESETS[skeleton]
        if preset is not None:
            joint_map = check_joint_map(preset.joint_map, names)
            preset_name = preset.name
            known_unit = UnitChoice(
                preset.metres_per_unit,
                f"preset {preset.name}: {preset.unit_name} ({preset.metres_per_unit:g} m/unit)",
            )
        else:
            joint_map = auto_joint_map(names, motion.parents, motion.rest_positions())
            preset_name = "auto"
            # The cgspeed CMU rig's own names, with any namespace prefix dropped.
            bare = {name.rsplit(":", 1)[-1].lower() for name in names}
            cgspeed = {"lhipjoint", "rhipjoint", "lowerback"} <= bare
    else:
        raise SkeletonMappingError(
            f"skeleton is {skeleton!r}; expected auto, one of {', '.join(SKELETON_PRESETS)}, "
            "or a mapping of the 16 canonical joints to source joint names"
        )
    raw = motion.world_positions([joint_map[joint] for joint in JOINT_NAMES])
    _check_y_up(raw, source)
    unit = resolve_units(units)
    if unit is None:
        unit = _preset_unit_if_human(raw, known_unit) or detect_units(
            raw, cgspeed_candidate=cgspeed
        )
    frames = raw * unit.metres_per_unit
    metadata: dict[str, Any] = {
        "skeleton": preset_name,
        "metres_per_unit": unit.metres_per_unit,
        "unit_rule": unit.rule,
        "source_frames": motion.n_frames,
        "frame_time_s": motion.frame_time,
        "joint_map": dict(joint_map),
    }
    if cleanup is not None and cleanup.any:
        frames, report = apply_cleanup(frames, motion.fps, cleanup)
        metadata["cleanup"] = report
    return Gait(frames=frames, fps=motion.fps, source=source, metadata=metadata)


def _check_y_up(raw: np.ndarray, source: str) -> None:
    """Refuse a skeleton that does not stand along +y (a z-up export, say), naming what it saw.

    The test: the median over frames of ``(y_head - y_root) / |head - root|`` must exceed 0.5,
    i.e. the trunk is within 60 degrees of vertical. Every file in ../shared/data gives > 0.9.
    """
    trunk = raw[:, JOINT_INDEX["head"]] - raw[:, JOINT_INDEX["root"]]
    length = np.linalg.norm(trunk, axis=1)
    upright = np.median(trunk[:, 1] / np.maximum(length, 1e-12))
    if not upright > 0.5:
        axis = "xyz"[int(np.argmax(np.abs(np.median(trunk, axis=0))))]
        raise GaitValidationError(
            f"{source or 'BVH'}: the head is not above the root along +y (median vertical share "
            f"of root->head {upright:.2f}; the trunk runs mostly along {axis}); expected a y-up "
            "BVH, as the importer does not rotate skeletons"
        )


def _preset_unit_if_human(raw: np.ndarray, known: UnitChoice | None) -> UnitChoice | None:
    """The preset's unit, unless it would make the figure inhuman (a rescaled export, say).

    Then ``detect_units`` decides instead, and its rule says the preset's unit was overruled.
    """
    if known is None:
        return None
    low, high = HUMAN_HEIGHT_RANGE_M
    height = standing_height(raw) * known.metres_per_unit
    if low <= height <= high:
        return known
    return None


def _skeleton_from_file(skeleton: SkeletonArg) -> SkeletonArg:
    """A ``.json`` path given as the skeleton becomes the mapping it holds."""
    if not (isinstance(skeleton, str) and skeleton.strip().lower().endswith(".json")):
        return skeleton
    path = Path(skeleton.strip())
    if not path.is_file():
        raise SkeletonMappingError(f"skeleton map file {path} does not exist")
    try:
        mapping = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SkeletonMappingError(f"skeleton map file {path} is not valid JSON ({exc})") from exc
    if not isinstance(mapping, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in mapping.items()
    ):
        raise SkeletonMappingError(
            f"skeleton map file {path} holds {type(mapping).__name__}; expected an object "
            '{"root": "<source joint>", ...} of the 16 canonical joints'
        )
    return mapping
