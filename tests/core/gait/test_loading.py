"""load_gait and expand_gait_paths: dispatch, metadata, errors, and real-data sanity.

The sanity checks run on every BVH file in ../shared/data: the import must come out in metres,
upright, human-sized, and with left and right the right way round.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from service.core.gait import (
    JOINT_INDEX,
    CleanupOptions,
    Gait,
    GaitValidationError,
    SkeletonMappingError,
    UnitsError,
    expand_gait_paths,
    load_gait,
    parse_bvh,
)
from service.core.gait.loading import UnsupportedGaitFile
from service.core.gait.units import standing_height
from tests.conftest import SHARED_DATA

BVH_FILES = sorted(SHARED_DATA.rglob("*.bvh")) if SHARED_DATA.is_dir() else []
EXPECTED_PRESET = {
    "bandai_namco": "bandai",
    "100style": "100style",
    "cmu_bvh11": "cmu_max",
    "cmu_iclone": "cc_iclone",
    "pymo_demo": "pymo",
}


def _family(path: Path) -> str:
    return path.relative_to(SHARED_DATA).parts[0]


def test_shared_data_has_the_documented_58_bvh_files(shared_data: Path) -> None:
    assert len(sorted(shared_data.rglob("*.bvh"))) == 58


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_every_shared_bvh_imports_sane(path: Path, shared_data: Path) -> None:
    gait = load_gait(path)
    assert isinstance(gait, Gait)
    assert gait.source == str(path)
    meta = gait.metadata
    assert meta["skeleton"] == EXPECTED_PRESET[_family(path)]
    assert meta["source_frames"] == gait.n_frames
    assert set(meta) >= {"skeleton", "metres_per_unit", "unit_rule", "source_frames", "joint_map"}
    frames = gait.frames
    y = frames[..., 1]
    head, neck, root = (y[:, JOINT_INDEX[j]] for j in ("head", "neck", "root"))
    assert np.mean((head > neck) & (neck > root)) > 0.99
    assert 1.0 <= standing_height(frames) <= 2.2
    assert _median_heading_cosine(gait) > 0.5


def _median_heading_cosine(gait: Gait) -> float:
    """Median cosine between the root's travel and the pelvis-facing direction, while moving."""
    f = gait.frames
    half = max(1, round(0.25 * gait.fps))
    root = f[:, JOINT_INDEX["root"]]
    travel = root[2 * half :] - root[: -2 * half]
    travel[:, 1] = 0.0
    speed = np.linalg.norm(travel, axis=1) / (2 * half / gait.fps)
    lateral = f[half:-half, JOINT_INDEX["left_hip"]] - f[half:-half, JOINT_INDEX["right_hip"]]
    facing = np.cross(lateral, np.array([0.0, 1.0, 0.0]))
    facing[:, 1] = 0.0
    moving = speed > 0.3
    assert moving.sum() >= 5, "the clip never walks"
    cos = np.einsum("ti,ti->t", travel, facing)[moving] / (
        np.linalg.norm(travel[moving], axis=1) * np.linalg.norm(facing[moving], axis=1)
    )
    return float(np.median(cos))


def test_units_and_presets_are_recorded(shared_data: Path) -> None:
    gait = load_gait(shared_data / "cmu_bvh11" / "131_01.bvh")
    assert gait.metadata["metres_per_unit"] == pytest.approx(0.056444)
    assert "preset cmu_max" in gait.metadata["unit_rule"]
    assert gait.metadata["joint_map"]["neck"] == "lowerneck"
    assert gait.fps == pytest.approx(120.0, rel=1e-4)


def test_explicit_units_scale_positions_exactly(shared_data: Path) -> None:
    path = shared_data / "bandai_namco" / "dataset-1" / "dataset-1_walk_normal_002.bvh"
    in_cm = load_gait(path)
    in_mm = load_gait(path, units="mm")
    factor = load_gait(path, units="0.02")
    np.testing.assert_allclose(in_mm.frames * 10, in_cm.frames, rtol=1e-12)
    np.testing.assert_allclose(factor.frames, in_cm.frames * 2, rtol=1e-12)
    assert in_mm.metadata["unit_rule"] == "given: mm"


def test_named_preset_and_explicit_mapping_agree_with_auto(shared_data: Path) -> None:
    path = shared_data / "100style" / "Rushed_FW.bvh"
    auto = load_gait(path)
    named = load_gait(path, skeleton="100STYLE")
    custom = load_gait(path, skeleton=auto.metadata["joint_map"], units="cm")
    np.testing.assert_array_equal(auto.frames, named.frames)
    np.testing.assert_array_equal(auto.frames, custom.frames)
    assert custom.metadata["skeleton"] == "custom"


def test_wrong_preset_names_the_missing_joints(shared_data: Path) -> None:
    with pytest.raises(SkeletonMappingError, match=r"UpperArm_L.*the skeleton has"):
        load_gait(shared_data / "100style" / "Rushed_FW.bvh", skeleton="bandai")
    with pytest.raises(SkeletonMappingError, match="expected auto, one of bandai, 100style"):
        load_gait(shared_data / "100style" / "Rushed_FW.bvh", skeleton="mixamo")


def test_cleanup_is_recorded_and_off_by_default(shared_data: Path) -> None:
    path = shared_data / "cmu_iclone" / "007_04.bvh"
    plain = load_gait(path)
    cleaned = load_gait(path, cleanup=CleanupOptions(drop_tpose=True))
    assert "cleanup" not in plain.metadata
    assert cleaned.metadata["cleanup"]["dropped_leading"] == 1
    assert cleaned.n_frames == plain.n_frames - 1
    assert cleaned.metadata["source_frames"] == plain.n_frames
    np.testing.assert_array_equal(cleaned.frames, plain.frames[1:])


def test_unsupported_suffix_and_missing_file(tmp_path: Path) -> None:
    odd = tmp_path / "walk.c3d"
    odd.write_bytes(b"\0")
    with pytest.raises(
        UnsupportedGaitFile, match=r"unsupported suffix '\.c3d'; expected one of .bvh"
    ):
        load_gait(odd)
    with pytest.raises(FileNotFoundError, match=r"nope\.bvh"):
        load_gait(tmp_path / "nope.bvh")


def test_joint_arrays_dispatch_and_reject_bvh_options(tmp_path: Path) -> None:
    frames = np.random.default_rng(0).normal(size=(5, 16, 3))
    path = tmp_path / "g.json"
    path.write_text(json.dumps({"fps": 50, "joints": frames.tolist()}))
    gait = load_gait(path)
    np.testing.assert_array_equal(gait.frames, frames)
    assert gait.fps == 50.0
    with pytest.raises(UnsupportedGaitFile, match="applies to BVH files"):
        load_gait(path, skeleton="bandai")
    npy = tmp_path / "g.npy"
    np.save(npy, frames)
    assert load_gait(npy, fps=25).fps == 25.0


def test_fps_for_a_bvh_is_refused(shared_data: Path) -> None:
    with pytest.raises(GaitValidationError, match="has its own"):
        load_gait(shared_data / "cmu_bvh11" / "131_01.bvh", fps=30)


def test_auto_units_error_asks_for_units(tmp_path: Path) -> None:
    # A tiny figure: 0.3 units from head to feet fits no candidate unit.
    text = _tiny_walker_bvh(scale=0.15)
    path = tmp_path / "tiny.bvh"
    path.write_text(text)
    with pytest.raises(UnitsError, match="pass --units"):
        load_gait(path)
    assert load_gait(path, units=5.0).metadata["metres_per_unit"] == 5.0


def _tiny_walker_bvh(scale: float) -> str:
    """A Mixamo-named skeleton standing ~1.0*scale*... units tall; two frames."""

    def off(x: float, y: float, z: float) -> str:
        return f"OFFSET {x * scale:.6f} {y * scale:.6f} {z * scale:.6f}"

    leg = """JOINT {s}UpLeg
{{ {o1}
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT {s}Leg
{{ {o2}
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT {s}Foot
{{ {o3}
CHANNELS 3 Zrotation Xrotation Yrotation
End Site
{{ {o4} }}
}} }} }}"""
    arm = """JOINT {s}Shoulder
{{ {o1}
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT {s}Arm
{{ {o2}
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT {s}ForeArm
{{ {o3}
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT {s}Hand
{{ {o4}
CHANNELS 3 Zrotation Xrotation Yrotation
End Site
{{ {o4} }}
}} }} }} }}"""
    parts = []
    for s, sign in (("Left", 1), ("Right", -1)):
        parts.append(
            leg.format(
                s=s,
                o1=off(sign * 1, -0.5, 0),
                o2=off(0, -4, 0),
                o3=off(0, -4, 0),
                o4=off(0, -0.5, 1),
            )
        )
    arms = []
    for s, sign in (("Left", 1), ("Right", -1)):
        arms.append(
            arm.format(
                s=s,
                o1=off(sign * 0.5, 2, 0),
                o2=off(sign * 1, 0, 0),
                o3=off(0, -3, 0),
                o4=off(0, -2.5, 0),
            )
        )
    hierarchy = (
        "HIERARCHY\nROOT Hips\n{ " + off(0, 9, 0) + "\nCHANNELS 6 Xposition Yposition Zposition "
        "Zrotation Xrotation Yrotation\n"
        + "\n".join(parts)
        + "\nJOINT Spine\n{ "
        + off(0, 2, 0)
        + "\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
        + "JOINT Spine1\n{ "
        + off(0, 2, 0)
        + "\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
        + "\n".join(arms)
        + "\nJOINT Neck\n{ "
        + off(0, 2, 0)
        + "\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
        + "JOINT Head\n{ "
        + off(0, 1, 0)
        + "\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
        + "End Site\n{ "
        + off(0, 1.5, 0)
        + " }\n} } } } }\n"
    )
    n_channels = 6 + 3 * (2 * 3 + 2 * 4 + 4)
    motion = "MOTION\nFrames: 2\nFrame Time: 0.04\n" + (" ".join(["0"] * n_channels) + "\n") * 2
    return hierarchy + motion


def test_expand_gait_paths_sorts_folders_and_keeps_files(tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    for name in ("b/2.bvh", "b/1.CSV", "b/skip.txt", "a.json", "c.npy"):
        (tmp_path / name).write_text("")
    got = expand_gait_paths(
        [tmp_path / "c.npy", tmp_path / "b", tmp_path / "a.json", tmp_path / "b"]
    )
    assert got == [
        tmp_path / "c.npy",
        tmp_path / "b" / "1.CSV",
        tmp_path / "b" / "2.bvh",
        tmp_path / "a.json",
    ]
    assert expand_gait_paths([tmp_path])[0] == tmp_path / "a.json"
    with pytest.raises(FileNotFoundError, match="missing"):
        expand_gait_paths([tmp_path / "missing"])


def test_a_z_up_skeleton_is_refused_not_mangled(shared_data: Path, tmp_path: Path) -> None:
    # Swap the y and z offsets of the CMU rig: its trunk now runs along z.
    text = (shared_data / "cmu_bvh11" / "131_01.bvh").read_text()
    head, motion = text.split("MOTION", 1)

    def swap(line: str) -> str:
        parts = line.split()
        if parts and parts[0] == "OFFSET":
            return line.replace(line.strip(), f"OFFSET {parts[1]} {parts[3]} {parts[2]}")
        return line

    path = tmp_path / "z_up.bvh"
    path.write_text("\n".join(swap(line) for line in head.splitlines()) + "\nMOTION" + motion)
    with pytest.raises(GaitValidationError, match=r"not above the root along \+y.*along z"):
        load_gait(path, units="cm")


def test_a_byte_order_mark_is_accepted(shared_data: Path, tmp_path: Path) -> None:
    source = shared_data / "pymo_demo" / "AV_8Walk_Meredith_HVHA_Rep1.bvh"
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + source.read_bytes())
    np.testing.assert_array_equal(load_gait(path).frames, load_gait(source).frames)


def test_a_bvh_with_one_frame_is_refused(shared_data: Path, tmp_path: Path) -> None:
    text = (shared_data / "pymo_demo" / "AV_8Walk_Meredith_HVHA_Rep1.bvh").read_text()
    head, motion = text.split("Frames:", 1)
    lines = motion.splitlines()
    path = tmp_path / "one.bvh"
    path.write_text(head + "Frames: 1\n" + lines[1] + "\n" + lines[2] + "\n")
    with pytest.raises(GaitValidationError, match=r"one\.bvh: the motion has 1 frame\(s\)"):
        load_gait(path)


def test_bvh_fps_is_the_nominal_rate(shared_data: Path) -> None:
    gait = load_gait(shared_data / "cmu_iclone" / "007_12.bvh")
    assert gait.fps == 60.0
    assert gait.metadata["frame_time_s"] == pytest.approx(0.016667)


def test_metadata_is_plain_json(shared_data: Path, tmp_path: Path) -> None:
    options = CleanupOptions(drop_tpose=True, trim_straight=True, smooth_window_s=0.1)
    bvh = load_gait(shared_data / "cmu_iclone" / "007_04.bvh", cleanup=options)
    decoded = json.loads(json.dumps(bvh.metadata))
    assert decoded == bvh.metadata
    assert decoded["cleanup"]["smooth_window_frames"] == 5
    frames = np.zeros((60, 16, 3))
    frames[:, :, 2] = np.arange(60)[:, None] * 0.04  # 1.2 m/s at 30 fps along +z
    frames[:, JOINT_INDEX["head"], 1] = 1.6
    path = tmp_path / "line.json"
    path.write_text(json.dumps({"fps": 30, "joints": frames.tolist()}))
    arrays = load_gait(path, cleanup=CleanupOptions(trim_straight=True))
    assert json.loads(json.dumps(arrays.metadata)) == arrays.metadata
    assert arrays.metadata["cleanup"]["kept"] == [0, 60]
    assert arrays.metadata["skeleton"] == "canonical"


def test_a_rescaled_preset_rig_falls_back_to_the_height_rule(
    shared_data: Path, tmp_path: Path
) -> None:
    # The Bandai take in metres: offsets and position channels divided by 100.
    source = shared_data / "bandai_namco" / "dataset-1" / "dataset-1_walk_normal_002.bvh"
    motion = parse_bvh(source.read_text())
    columns = np.array([c.endswith("position") for j in motion.joints for c in j.channels])
    values = np.where(columns, motion.motion / 100.0, motion.motion)
    head = source.read_text().split("MOTION")[0]
    head = re.sub(
        r"OFFSET\s+(\S+)\s+(\S+)\s+(\S+)",
        lambda m: "OFFSET " + " ".join(repr(float(v) / 100.0) for v in m.groups()),
        head,
    )
    body = "\n".join(" ".join(repr(float(v)) for v in row) for row in values)
    path = tmp_path / "metres.bvh"
    path.write_text(f"{head}MOTION\nFrames: {motion.n_frames}\nFrame Time: 0.0333333\n{body}\n")
    gait = load_gait(path)
    assert gait.metadata["skeleton"] == "bandai"
    assert gait.metadata["metres_per_unit"] == 1.0
    assert gait.metadata["unit_rule"].startswith("auto: standing height")
    np.testing.assert_allclose(gait.frames, load_gait(source).frames, atol=1e-9)


def test_skeleton_map_from_a_json_file(shared_data: Path, tmp_path: Path) -> None:
    path = shared_data / "cmu_bvh11" / "131_02.bvh"
    preset = load_gait(path)
    mapping = dict(preset.metadata["joint_map"]) | {"neck": "Neck"}  # the upper neck instead
    map_file = tmp_path / "map.json"
    map_file.write_text(json.dumps(mapping))
    custom = load_gait(path, skeleton=str(map_file), units="0.056444")
    assert custom.metadata["skeleton"] == "custom"
    assert custom.metadata["joint_map"]["neck"] == "Neck"
    neck = JOINT_INDEX["neck"]
    assert (custom.frames[:, neck, 1] > preset.frames[:, neck, 1]).all()
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(SkeletonMappingError, match="holds list; expected an object"):
        load_gait(path, skeleton=str(tmp_path / "list.json"))
    with pytest.raises(SkeletonMappingError, match="does not exist"):
        load_gait(path, skeleton=str(tmp_path / "absent.json"))
