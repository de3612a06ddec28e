"""Mapping a source skeleton's joints onto the paper's 16 (METHOD.md section 1).

Named presets cover the skeletons of ``../shared/data``; ``auto_joint_map`` maps a skeleton it has
never seen from its joint names and its hierarchy, and refuses (listing what it found) rather than
guess. Choices shared by both, as in the data README:

* shoulder = the upper-arm origin (glenohumeral joint), not the clavicle;
* hand = the wrist; foot = the ankle, not the toe;
* neck = the base of the neck, the lowest neck joint on the root-to-head path;
* spine = the torso joint nearest the middle of root->neck (see ``auto_joint_map``);
* a skeleton without a neck joint (the PyMO clip) uses the head joint's origin, the top of the
  neck, as the neck and the head's End Site as the head.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from service.core.gait.bvh import END_SITE_SUFFIX
from service.core.gait.gait import JOINT_NAMES, GaitValidationError
from service.core.gait.units import CGSPEED_METRES_PER_UNIT

__all__ = [
    "SKELETON_PRESETS",
    "SkeletonMappingError",
    "SkeletonPreset",
    "auto_joint_map",
    "check_joint_map",
    "detect_preset",
]


class SkeletonMappingError(GaitValidationError):
    """A skeleton's joints cannot be mapped onto the 16; the message lists what was found."""


@dataclass(frozen=True)
class SkeletonPreset:
    """A known skeleton: its name, the source joint of each canonical joint and its unit.

    ``signature`` are joint names that must all be present for ``detect_preset`` to pick it,
    ``absent`` names that must not be (the PyMO preset is told apart from a Mixamo-like rig by
    having no ``Neck``).
    """

    name: str
    joint_map: Mapping[str, str]
    metres_per_unit: float
    unit_name: str
    signature: frozenset[str] = field(default_factory=frozenset)
    absent: frozenset[str] = field(default_factory=frozenset)


def _sided(template: Mapping[str, str], left: str, right: str) -> dict[str, str]:
    """Expand ``{side}`` in a per-side template into the left_ and right_ canonical joints."""
    out: dict[str, str] = {}
    for joint, name in template.items():
        out[f"left_{joint}"] = name.format(side=left)
        out[f"right_{joint}"] = name.format(side=right)
    return out


def _ordered(joint_map: Mapping[str, str]) -> dict[str, str]:
    return {joint: joint_map[joint] for joint in JOINT_NAMES}


_BANDAI = _ordered(
    {"root": "Hips", "spine": "Chest", "neck": "Neck", "head": "Head"}
    | _sided(
        {
            "shoulder": "UpperArm_{side}",
            "elbow": "LowerArm_{side}",
            "hand": "Hand_{side}",
            "hip": "UpperLeg_{side}",
            "knee": "LowerLeg_{side}",
            "foot": "Foot_{side}",
        },
        "L",
        "R",
    )
)
_MAX_STYLE = {
    "shoulder": "{side}Shoulder",
    "elbow": "{side}Elbow",
    "hand": "{side}Wrist",
    "hip": "{side}Hip",
    "knee": "{side}Knee",
    "foot": "{side}Ankle",
}
_100STYLE = _ordered(
    {"root": "Hips", "spine": "Chest2", "neck": "Neck", "head": "Head"}
    | _sided(_MAX_STYLE, "Left", "Right")
)
_CMU_MAX = _ordered(
    {"root": "Hips", "spine": "Chest", "neck": "lowerneck", "head": "Head"}
    | _sided(_MAX_STYLE, "Left", "Right")
)
_CC_ICLONE = _ordered(
    {
        "root": "CC_Base_Hip",
        "spine": "CC_Base_Spine02",
        "neck": "CC_Base_NeckTwist01",
        "head": "CC_Base_Head",
    }
    | _sided(
        {
            "shoulder": "CC_Base_{side}_Upperarm",
            "elbow": "CC_Base_{side}_Forearm",
            "hand": "CC_Base_{side}_Hand",
            "hip": "CC_Base_{side}_Thigh",
            "knee": "CC_Base_{side}_Calf",
            "foot": "CC_Base_{side}_Foot",
        },
        "L",
        "R",
    )
)
_PYMO = _ordered(
    {"root": "Hips", "spine": "Spine", "neck": "Head", "head": "Head" + END_SITE_SUFFIX}
    | _sided(
        {
            "shoulder": "{side}Arm",
            "elbow": "{side}ForeArm",
            "hand": "{side}Hand",
            "hip": "{side}UpLeg",
            "knee": "{side}Leg",
            "foot": "{side}Foot",
        },
        "Left",
        "Right",
    )
)

# Units are facts about these skeletons: centimetres for the Bandai Namco, 100STYLE and Reallusion
# CC rigs; the cgspeed CMU conversion's 0.056444 m per unit (its scaled copies equal the
# originals x 0.05644); inches for the PyMO clip (its hip height is 35.4 units).
SKELETON_PRESETS: dict[str, SkeletonPreset] = {
    "bandai": SkeletonPreset(
        "bandai", _BANDAI, 0.01, "cm", frozenset({"joint_Root", *_BANDAI.values()})
    ),
    "100style": SkeletonPreset(
        "100style",
        _100STYLE,
        0.01,
        "cm",
        frozenset({"Chest3", "Chest4", "LeftCollar", "RightCollar", *_100STYLE.values()}),
    ),
    "cmu_max": SkeletonPreset(
        "cmu_max",
        _CMU_MAX,
        CGSPEED_METRES_PER_UNIT,
        "cgspeed CMU unit",
        frozenset({"LHipJoint", "RHipJoint", "lowerback", *_CMU_MAX.values()}),
    ),
    "cc_iclone": SkeletonPreset(
        "cc_iclone", _CC_ICLONE, 0.01, "cm", frozenset(_CC_ICLONE.values())
    ),
    "pymo": SkeletonPreset(
        "pymo",
        _PYMO,
        0.0254,
        "in",
        frozenset(_PYMO.values()),
        absent=frozenset({"Neck", "Neck1", "neck"}),
    ),
}


def detect_preset(joint_names: Sequence[str]) -> SkeletonPreset | None:
    """The preset whose signature joints are all present (and ``absent`` ones not), if any."""
    names = set(joint_names)
    for preset in SKELETON_PRESETS.values():
        if preset.signature <= names and not preset.absent & names:
            return preset
    return None


def check_joint_map(joint_map: Mapping[str, str], joint_names: Sequence[str]) -> dict[str, str]:
    """Validate a canonical -> source mapping against a skeleton; return it in canonical order.

    Raises
    ------
    SkeletonMappingError
        Naming the canonical joints that are missing or unknown, the source joints that do not
        exist in the skeleton, and source joints whose name occurs twice (which one is meant
        would be a guess).
    """
    unknown = sorted(set(joint_map) - set(JOINT_NAMES))
    if unknown:
        raise SkeletonMappingError(
            f"joint map has unknown canonical joints {unknown}; expected {list(JOINT_NAMES)}"
        )
    missing = [joint for joint in JOINT_NAMES if joint not in joint_map]
    if missing:
        raise SkeletonMappingError(f"joint map does not give {missing}")
    names = set(joint_names)
    absent = {joint: joint_map[joint] for joint in JOINT_NAMES if joint_map[joint] not in names}
    if absent:
        raise SkeletonMappingError(
            f"joint map names source joints the skeleton does not have: {absent}; "
            f"the skeleton has {list(joint_names)}"
        )
    counts = Counter(joint_names)
    ambiguous = sorted({joint_map[j] for j in JOINT_NAMES if counts[joint_map[j]] > 1})
    if ambiguous:
        raise SkeletonMappingError(
            f"joint map names source joints that occur more than once in the skeleton: "
            f"{ambiguous}; rename them in the file or map other joints"
        )
    return {joint: joint_map[joint] for joint in JOINT_NAMES}


# ---------------------------------------------------------------------------------------------
# Automatic mapping
# ---------------------------------------------------------------------------------------------

_LEFT = {"left", "l", "lft"}
_RIGHT = {"right", "r", "rt", "rgt"}
_HAND = {"hand", "wrist"}
_ELBOW = {"forearm", "lowerarm", "elbow", "lowarm"}
_FOOT = {"foot", "ankle"}
_KNEE = {"leg", "lowerleg", "knee", "calf", "shin", "lowleg"}
_HEAD = {"head"}
# Some rigs glue the side letter to the part ("lhand", "LHipJoint", "RightUpLeg").
_GLUED_SIDE = re.compile(r"^(left|right|l|r)(?=[a-z]{3,})")


def _split_name(name: str) -> tuple[str | None, str]:
    """(side, part) of a joint name: side "left"/"right"/None, part lower-case without side.

    ``"mixamorig:LeftForeArm"`` -> ("left", "forearm"); ``"UpperArm_L"`` -> ("left", "upperarm");
    ``"CC_Base_L_Calf"`` -> ("left", "calf"); ``"lhand"`` -> ("left", "hand").
    """
    base = name.rsplit(":", 1)[-1] if END_SITE_SUFFIX not in name else name
    base = re.sub(r"^(CC_Base_|Bip\d+[ _]|Character\d*_|Bone_)", "", base)
    spaced = re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", base)
    spaced = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1 \2", spaced)
    tokens = [t for t in re.split(r"[\s_.\-]+", spaced.lower()) if t]
    side: str | None = None
    rest: list[str] = []
    for token in tokens:
        if side is None and token in _LEFT:
            side = "left"
        elif side is None and token in _RIGHT:
            side = "right"
        else:
            rest.append(token)
    part = "".join(rest)
    if side is None:
        glued = _GLUED_SIDE.match(part)
        if glued and part[glued.end() :] in _HAND | _ELBOW | _FOOT | _KNEE | {"hipjoint"}:
            side = "left" if glued.group(1).startswith("l") else "right"
            part = part[glued.end() :]
    return side, part


def _path_to_root(parents: Sequence[int], index: int) -> list[int]:
    chain = []
    while index >= 0:
        chain.append(index)
        index = parents[index]
    return chain


def auto_joint_map(
    joint_names: Sequence[str],
    parents: Sequence[int],
    rest_positions: NDArray[np.float64],
) -> dict[str, str]:
    """Map an unseen skeleton onto the 16 canonical joints from names and hierarchy.

    Parameters
    ----------
    joint_names : sequence of str
        Source joint names, End Sites as ``"<parent>:end_site"`` (``BvhMotion.joint_names``).
    parents : sequence of int
        Parent index of each joint, -1 for the root (``BvhMotion.parents``).
    rest_positions : ndarray, shape (J, 3)
        Rest-pose world positions (``BvhMotion.rest_positions()``), used to pick the spine.

    Returns
    -------
    dict
        Canonical joint name -> source joint name, in canonical order.

    Raises
    ------
    SkeletonMappingError
        Listing the canonical joints that could not be found and the source joint names.

    Notes
    -----
    Names are split into a side (Left/L/l/Right/R/r as a word, prefix or suffix) and a part, after
    dropping a namespace (``mixamorig:``) and the ``CC_Base_`` prefix. Per side:

    * hand = a joint whose part is hand or wrist; elbow = its nearest ancestor named forearm,
      lower arm or elbow (twist bones are skipped because their parts differ); shoulder = the
      elbow's parent, which is the upper-arm origin in every rig family (the clavicle is above
      it, whatever it is called: Shoulder in Mixamo, Collar in 3ds Max, Clavicle in CC);
    * foot = a joint whose part is foot or ankle, knee = its nearest ancestor named leg, lower
      leg, knee, calf or shin, hip = the knee's parent.

    If a side has several candidate hands or feet, the one nearest the root in the hierarchy is
    taken (a wrist before a hand bone below it). The root is the lowest common ancestor of the
    two hips and the head (so a static container above the pelvis, like ``joint_Root`` or
    ``RL_BoneRoot``, is skipped). Head = the joint named head nearest the root in the
    hierarchy; neck = the joint nearest the root on that path whose part contains "neck"
    (``lowerneck`` before ``Neck`` in the CMU rig).
    Spine = among the joints strictly between root and neck, the one whose ratio
    ``|root - j| / (|root - j| + |j - neck|)`` in the rest pose is nearest 0.5 (METHOD.md asks
    for the mid back). Without a neck joint, the head joint becomes the neck and its End Site the
    head (the PyMO stand-in). A mapping that would use one source joint twice (an elbow hung
    straight off the chest, say) is refused.
    """
    names = list(joint_names)
    n = len(names)
    if len(parents) != n or rest_positions.shape != (n, 3):
        raise SkeletonMappingError(
            f"got {n} names, {len(parents)} parents and rest positions of shape "
            f"{rest_positions.shape}; expected one of each per joint"
        )
    split = [_split_name(name) for name in names]
    is_site = [END_SITE_SUFFIX in name for name in names]
    depth = [len(_path_to_root(parents, i)) for i in range(n)]
    found: dict[str, int] = {}
    problems: list[str] = []

    def first_by_depth(candidates: list[int]) -> int | None:
        return min(candidates, key=lambda i: (depth[i], i)) if candidates else None

    for side in ("left", "right"):
        for end_parts, mid_parts, end, mid, top in (
            (_HAND, _ELBOW, "hand", "elbow", "shoulder"),
            (_FOOT, _KNEE, "foot", "knee", "hip"),
        ):
            ends = [
                i
                for i in range(n)
                if not is_site[i] and split[i][0] == side and split[i][1] in end_parts
            ]
            # The end joint must hang below a mid joint of the same side.
            chains = []
            for i in ends:
                mids = [
                    a
                    for a in _path_to_root(parents, i)[1:]
                    if split[a][0] == side and split[a][1] in mid_parts
                ]
                if mids:
                    chains.append((i, mids[0]))
            if not chains:
                problems.append(
                    f"{side}_{end}/{side}_{mid}/{side}_{top} (no {side} "
                    f"{'/'.join(sorted(end_parts))} joint below a "
                    f"{'/'.join(sorted(mid_parts))} joint)"
                )
                continue
            end_i, mid_i = min(chains, key=lambda c: (depth[c[0]], c[0]))
            found[f"{side}_{end}"] = end_i
            found[f"{side}_{mid}"] = mid_i
            if parents[mid_i] < 0:
                problems.append(f"{side}_{top} ({names[mid_i]} has no parent)")
            else:
                found[f"{side}_{top}"] = parents[mid_i]

    heads = [i for i in range(n) if not is_site[i] and split[i][1] in _HEAD]
    head_i = first_by_depth(heads)
    if head_i is None:
        problems.append("head (no joint named head)")
    if problems:
        raise SkeletonMappingError(
            "cannot map the skeleton onto the 16 joints: missing "
            + "; ".join(problems)
            + f". The skeleton has joints {[nm for nm in names if END_SITE_SUFFIX not in nm]}"
            + "; pass an explicit joint map or a preset name instead"
        )
    if head_i is None:  # already reported above; this narrows the type
        raise SkeletonMappingError("no head joint")
    root_i = _lowest_common_ancestor(parents, [found["left_hip"], found["right_hip"], head_i])
    found["root"] = root_i
    path = _path_to_root(parents, head_i)[::-1]  # root of the file ... head
    path = path[path.index(root_i) :]
    necks = [i for i in path[1:-1] if "neck" in split[i][1]]
    if necks:
        neck_i = necks[0]
        found["head"] = head_i
    else:
        sites = [i for i in range(n) if is_site[i] and parents[i] == head_i]
        if not sites:
            raise SkeletonMappingError(
                f"the skeleton has no neck joint and its head {names[head_i]!r} has no End Site "
                "to stand in for the head; pass an explicit joint map"
            )
        neck_i = head_i
        found["head"] = sites[0]
    found["neck"] = neck_i
    torso = path[1 : path.index(neck_i)]
    if not torso:
        raise SkeletonMappingError(
            f"no torso joint between the root {names[root_i]!r} and the neck {names[neck_i]!r}; "
            "cannot choose a spine joint; pass an explicit joint map"
        )
    root_p, neck_p = rest_positions[root_i], rest_positions[neck_i]

    def mid_ratio_error(i: int) -> float:
        lower = float(np.linalg.norm(rest_positions[i] - root_p))
        upper = float(np.linalg.norm(neck_p - rest_positions[i]))
        total = lower + upper
        return abs(lower / total - 0.5) if total > 0 else 1.0

    found["spine"] = min(torso, key=lambda i: (mid_ratio_error(i), i))
    used: dict[int, list[str]] = {}
    for joint in JOINT_NAMES:
        used.setdefault(found[joint], []).append(joint)
    shared = {names[i]: joints for i, joints in used.items() if len(joints) > 1}
    if shared:
        raise SkeletonMappingError(
            f"the automatic mapping would use one source joint for several canonical joints "
            f"({shared}); the skeleton is too coarse to map; pass an explicit joint map"
        )
    return {joint: names[found[joint]] for joint in JOINT_NAMES}


def _lowest_common_ancestor(parents: Sequence[int], nodes: list[int]) -> int:
    common = None
    for node in nodes:
        chain = _path_to_root(parents, node)[::-1]
        if common is None:
            common = chain
        else:
            k = 0
            while k < min(len(common), len(chain)) and common[k] == chain[k]:
                k += 1
            common = common[:k]
    if not common:
        raise SkeletonMappingError("the hips and the head do not share an ancestor")
    return common[-1]
