"""Joint mapping: presets, detection, and the automatic mapper on renamed real hierarchies."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from service.core.gait import JOINT_NAMES, gait_from_bvh, load_gait, parse_bvh
from service.core.gait.bvh import BvhMotion
from service.core.gait.skeleton import (
    SKELETON_PRESETS,
    SkeletonMappingError,
    _split_name,
    auto_joint_map,
    check_joint_map,
    detect_preset,
)
from tests.conftest import SHARED_DATA

ONE_PER_FAMILY = {
    "bandai": "bandai_namco/dataset-1/dataset-1_walk_normal_002.bvh",
    "100style": "100style/Rushed_FW.bvh",
    "cmu_max": "cmu_bvh11/131_01.bvh",
    "cc_iclone": "cmu_iclone/007_12.bvh",
    "cc_iclone_with_bone_root": "cmu_iclone/002_01.bvh",
    "pymo": "pymo_demo/AV_8Walk_Meredith_HVHA_Rep1.bvh",
}
BVH_FILES = sorted(SHARED_DATA.rglob("*.bvh")) if SHARED_DATA.is_dir() else []


def _auto(motion: BvhMotion) -> dict[str, str]:
    return auto_joint_map(motion.joint_names, motion.parents, motion.rest_positions())


def _renamed(text: str, rename: dict[str, str] | None = None, *, how=None) -> str:
    """The BVH text with its ROOT/JOINT names replaced (by a dict, or a function of the name)."""

    def replace(match: re.Match[str]) -> str:
        name = match.group(2).strip()
        new = how(name) if how is not None else (rename or {}).get(name, name)
        return f"{match.group(1)} {new}"

    return re.sub(r"^(\s*(?:ROOT|JOINT))\s+(.+?)\s*$", replace, text, flags=re.MULTILINE)


def _read(family: str) -> str:
    return (SHARED_DATA / ONE_PER_FAMILY[family]).read_text()


@pytest.mark.parametrize("family", list(ONE_PER_FAMILY))
def test_presets_are_detected_by_joint_names(family: str, shared_data: Path) -> None:
    motion = parse_bvh(_read(family))
    preset = detect_preset(motion.joint_names)
    assert preset is not None
    assert preset.name == family.removesuffix("_with_bone_root")


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_auto_mapper_reproduces_the_preset_on_every_shared_file(path: Path) -> None:
    motion = parse_bvh(path.read_text())
    preset = detect_preset(motion.joint_names)
    assert preset is not None
    assert _auto(motion) == dict(preset.joint_map)


def test_preset_facts() -> None:
    assert {name: p.metres_per_unit for name, p in SKELETON_PRESETS.items()} == {
        "bandai": 0.01,
        "100style": 0.01,
        "cmu_max": 0.056444,
        "cc_iclone": 0.01,
        "pymo": 0.0254,
    }
    for preset in SKELETON_PRESETS.values():
        assert tuple(preset.joint_map) == JOINT_NAMES
    assert SKELETON_PRESETS["pymo"].joint_map["neck"] == "Head"
    assert SKELETON_PRESETS["pymo"].joint_map["head"] == "Head:end_site"
    assert SKELETON_PRESETS["cmu_max"].joint_map["left_shoulder"] == "LeftShoulder"


BANDAI_TO_MIXAMO = {
    "joint_Root": "Armature",
    "Hips": "Hips",
    "Spine": "Spine",
    "Chest": "Spine1",
    "Neck": "Neck",
    "Head": "Head",
    **{
        f"{bandai}_{s[0]}": f"{s}{mixamo}"
        for s in ("Left", "Right")
        for bandai, mixamo in (
            ("Shoulder", "Shoulder"),
            ("UpperArm", "Arm"),
            ("LowerArm", "ForeArm"),
            ("Hand", "Hand"),
            ("UpperLeg", "UpLeg"),
            ("LowerLeg", "Leg"),
            ("Foot", "Foot"),
            ("Toes", "ToeBase"),
        )
    },
}


@pytest.mark.parametrize("prefix", ["", "mixamorig:"])
def test_bandai_renamed_to_mixamo_maps_to_the_same_joints(prefix: str, shared_data: Path) -> None:
    rename = {old: prefix + new for old, new in BANDAI_TO_MIXAMO.items()}
    motion = parse_bvh(_renamed(_read("bandai"), rename))
    assert detect_preset(motion.joint_names) is None
    expected = {j: rename[n] for j, n in SKELETON_PRESETS["bandai"].joint_map.items()}
    assert _auto(motion) == expected
    # Same frames as the preset import, units decided from the height (cm).
    auto = gait_from_bvh(motion)
    preset = load_gait(shared_data / ONE_PER_FAMILY["bandai"])
    assert auto.metadata["skeleton"] == "auto"
    assert auto.metadata["metres_per_unit"] == 0.01
    assert auto.metadata["unit_rule"].startswith("auto: standing height")
    np.testing.assert_array_equal(auto.frames, preset.frames)


def test_100style_in_lower_case_maps_to_the_same_joints(shared_data: Path) -> None:
    motion = parse_bvh(_renamed(_read("100style"), how=str.lower))
    expected = {j: n.lower() for j, n in SKELETON_PRESETS["100style"].joint_map.items()}
    assert _auto(motion) == expected


def test_cc_rig_in_blender_side_suffix_style_maps_to_the_same_joints(shared_data: Path) -> None:
    def blender(name: str) -> str:
        base = name.removeprefix("CC_Base_")
        side = re.match(r"^([LR])_(.+)$", base)
        return f"{side.group(2)}.{side.group(1)}" if side else base

    motion = parse_bvh(_renamed(_read("cc_iclone"), how=blender))
    expected = {j: blender(n) for j, n in SKELETON_PRESETS["cc_iclone"].joint_map.items()}
    assert _auto(motion) == expected


def test_cmu_rig_in_upper_arm_underscore_style(shared_data: Path) -> None:
    rename = {
        f"{s}{old}": f"{new}_{s[0]}"
        for s in ("Left", "Right")
        for old, new in (
            ("Collar", "Clavicle"),
            ("Shoulder", "UpperArm"),
            ("Elbow", "LowerArm"),
            ("Wrist", "Hand"),
            ("Hip", "UpperLeg"),
            ("Knee", "LowerLeg"),
            ("Ankle", "Foot"),
        )
    }
    motion = parse_bvh(_renamed(_read("cmu_max"), rename))
    assert detect_preset(motion.joint_names) is None
    expected = {j: rename.get(n, n) for j, n in SKELETON_PRESETS["cmu_max"].joint_map.items()}
    assert _auto(motion) == expected
    # The cgspeed rig's names (LHipJoint, lowerback) still make its unit a candidate.
    gait = gait_from_bvh(motion)
    assert gait.metadata["metres_per_unit"] == pytest.approx(0.056444)


def test_neckless_skeleton_uses_the_documented_stand_in(shared_data: Path) -> None:
    motion = parse_bvh(_renamed(_read("pymo"), how=lambda n: "mixamorig:" + n))
    mapping = _auto(motion)
    assert mapping["neck"] == "mixamorig:Head"
    assert mapping["head"] == "mixamorig:Head:end_site"
    assert mapping["spine"] == "mixamorig:Spine"


def test_unmappable_skeleton_lists_missing_and_found(shared_data: Path) -> None:
    motion = parse_bvh(_renamed(_read("100style"), {"LeftWrist": "LeftPaw", "Head": "Skull"}))
    with pytest.raises(SkeletonMappingError) as info:
        _auto(motion)
    message = str(info.value)
    assert "left_hand/left_elbow/left_shoulder" in message
    assert "head (no joint named head)" in message
    assert "right_hand" not in message
    assert "'LeftPaw'" in message and "'Skull'" in message
    # And load_gait refuses rather than guessing.
    with pytest.raises(SkeletonMappingError, match="cannot map"):
        gait_from_bvh(motion)


def test_spine_is_the_torso_joint_nearest_the_middle() -> None:
    # Root at 0, torso joints at heights 1, 2, 6, neck at 10: the middle (5) is nearest 6.
    names = ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head"]
    parents = [-1, 0, 1, 2, 3, 4]
    rest = np.array([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 6, 0], [0, 10, 0], [0, 12, 0]], float)
    for side, sign in (("Left", 1), ("Right", -1)):
        base = len(names)
        names += [f"{side}Arm", f"{side}ForeArm", f"{side}Hand"]
        parents += [3, base, base + 1]
        rest = np.vstack([rest, [[sign, 9, 0], [sign * 3, 9, 0], [sign * 5, 9, 0]]])
        base = len(names)
        names += [f"{side}UpLeg", f"{side}Leg", f"{side}Foot"]
        parents += [0, base, base + 1]
        rest = np.vstack([rest, [[sign, 0, 0], [sign, -5, 0], [sign, -10, 0]]])
    mapping = auto_joint_map(names, parents, rest)
    assert mapping["spine"] == "Spine2"
    assert mapping["left_shoulder"] == "LeftArm" and mapping["right_foot"] == "RightFoot"
    rest[3] = [0, 9.5, 0]  # now Spine1 (ratio 0.2) is nearer the middle than Spine2 (0.95)
    assert auto_joint_map(names, parents, rest)["spine"] == "Spine1"


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("mixamorig:LeftForeArm", ("left", "forearm")),
        ("UpperArm_L", ("left", "upperarm")),
        ("CC_Base_R_Calf", ("right", "calf")),
        ("lhand", ("left", "hand")),
        ("LHipJoint", ("left", "hipjoint")),
        ("lowerback", (None, "lowerback")),
        ("RightUpLeg", ("right", "upleg")),
        ("hand.R", ("right", "hand")),
        ("l_wrist", ("left", "wrist")),
        ("Neck", (None, "neck")),
    ],
)
def test_name_splitting(name: str, expected: tuple[str | None, str]) -> None:
    assert _split_name(name) == expected


def test_check_joint_map_messages() -> None:
    names = ["a", "b"]
    with pytest.raises(SkeletonMappingError, match=r"unknown canonical joints \['pelvis'\]"):
        check_joint_map({"pelvis": "a"}, names)
    with pytest.raises(SkeletonMappingError, match=r"does not give \['spine', 'neck'"):
        check_joint_map({"root": "a"}, names)
    full = dict.fromkeys(JOINT_NAMES, "a") | {"head": "zz"}
    with pytest.raises(
        SkeletonMappingError, match=r"\{'head': 'zz'\}; the skeleton has \['a', 'b'\]"
    ):
        check_joint_map(full, names)


def test_3ds_max_biped_names_with_spaces(shared_data: Path) -> None:
    biped_parts = {
        "joint_Root": "",
        "Hips": "Pelvis",
        "Chest": "Spine1",
        "Shoulder": "Clavicle",
        "LowerArm": "Forearm",
        "UpperLeg": "Thigh",
        "LowerLeg": "Calf",
    }

    def biped(name: str) -> str:
        side = re.match(r"^(.+)_([LR])$", name)
        part, prefix = (side.group(1), side.group(2) + " ") if side else (name, "")
        return f"Bip01 {prefix}{biped_parts.get(part, part)}".rstrip()

    motion = parse_bvh(_renamed(_read("bandai"), how=biped))
    expected = {j: biped(n) for j, n in SKELETON_PRESETS["bandai"].joint_map.items()}
    assert expected["left_elbow"] == "Bip01 L Forearm"
    assert expected["root"] == "Bip01 Pelvis"
    assert _auto(motion) == expected


def test_a_coarse_skeleton_is_refused_rather_than_doubling_joints() -> None:
    # The forearms hang straight off the chest, so "shoulder" would be the chest itself.
    names = ["Hips", "Chest", "Neck", "Head"]
    parents = [-1, 0, 1, 2]
    rest = [[0, 0, 0], [0, 5, 0], [0, 10, 0], [0, 12, 0]]
    for side, s in (("Left", 1), ("Right", -1)):
        base = len(names)
        names += [f"{side}ForeArm", f"{side}Hand", f"{side}UpLeg", f"{side}Leg", f"{side}Foot"]
        parents += [1, base, 0, base + 2, base + 3]
        rest += [[3 * s, 9, 0], [5 * s, 9, 0], [s, 0, 0], [s, -5, 0], [s, -10, 0]]
    with pytest.raises(SkeletonMappingError, match=r"'Chest': \['spine', 'left_shoulder'"):
        auto_joint_map(names, parents, np.array(rest, dtype=float))


@pytest.mark.parametrize("family", list(ONE_PER_FAMILY))
def test_unseen_namespaced_rigs_get_the_preset_joints_and_unit(family: str) -> None:
    path = SHARED_DATA / ONE_PER_FAMILY[family]
    motion = parse_bvh(_renamed(path.read_text(), how=lambda n: "rig:" + n))
    assert detect_preset(motion.joint_names) is None
    auto = gait_from_bvh(motion)
    preset = load_gait(path)
    assert auto.metadata["skeleton"] == "auto"
    assert auto.metadata["metres_per_unit"] == preset.metadata["metres_per_unit"]
    np.testing.assert_array_equal(auto.frames, preset.frames)


def test_swapped_sides_are_caught_by_the_facing_check(shared_data: Path) -> None:
    from tests.core.gait.test_loading import _median_heading_cosine

    def swap(name: str) -> str:
        return name.replace("Left", "Tmp").replace("Right", "Left").replace("Tmp", "Right")

    path = shared_data / ONE_PER_FAMILY["100style"]
    mirrored = gait_from_bvh(parse_bvh(_renamed(path.read_text(), how=swap)))
    assert _median_heading_cosine(load_gait(path)) > 0.5
    assert _median_heading_cosine(mirrored) < -0.5


def test_a_duplicated_source_joint_name_is_ambiguous() -> None:
    names = [*JOINT_NAMES, "neck"]
    with pytest.raises(
        SkeletonMappingError, match=r"occur more than once in the skeleton: \['neck'\]"
    ):
        check_joint_map({j: j for j in JOINT_NAMES}, names)
    assert check_joint_map({j: j for j in JOINT_NAMES}, list(JOINT_NAMES))["neck"] == "neck"
