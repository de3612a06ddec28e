"""BVH parsing and forward kinematics on small hand-written files with hand-derived answers."""

from __future__ import annotations

import numpy as np
import pytest

from service.core.gait.bvh import BvhParseError, axis_rotations, nominal_fps, parse_bvh, read_bvh

TWO_JOINTS = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.04
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 0 0 0
0 0 0 0 0 90 90 0 0
"""


def test_two_joint_chain_hand_derived() -> None:
    motion = parse_bvh(TWO_JOINTS)
    assert motion.joint_names == ("Hips", "Chest", "Chest:end_site")
    assert motion.parents == (-1, 0, 1)
    assert motion.fps == pytest.approx(25.0)
    p = motion.world_positions()
    # Frame 0: translation only.
    np.testing.assert_allclose(p[0], [[1, 2, 3], [1, 12, 3], [1, 17, 3]], atol=1e-12)
    # Frame 1: root turned 90 deg about z, so +y maps to -x.
    np.testing.assert_allclose(p[1], [[0, 0, 0], [-10, 0, 0], [-15, 0, 0]], atol=1e-12)
    # Frame 2: root yaw 90 deg (y) leaves the chest straight up; the chest's roll 90 deg about z
    # sends its end site along -x in the chest frame, which the root yaw turns to +z.
    np.testing.assert_allclose(p[2], [[0, 0, 0], [0, 10, 0], [0, 10, 5]], atol=1e-12)


def test_channel_order_is_intrinsic_as_listed() -> None:
    # Same angles, two orders: R = Rz(a) Rx(b) versus Rx(b) Rz(a) applied to the child offset.
    text = TWO_JOINTS.replace("0 0 0 0 0 90 90 0 0", "0 0 0 30 50 0 0 0 0")
    zxy = parse_bvh(text).world_positions(["Chest"])[2, 0]
    xzy = parse_bvh(
        text.replace(
            "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
            "CHANNELS 6 Xposition Yposition Zposition Xrotation Zrotation Yrotation",
        )
    ).world_positions(["Chest"])[2, 0]
    a, b = np.radians(30), np.radians(50)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    # In the second file the columns are read as X=30, Z=50.
    rx30 = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    rz50 = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    np.testing.assert_allclose(zxy, rz @ rx @ [0, 10, 0], atol=1e-12)
    np.testing.assert_allclose(xzy, rx30 @ rz50 @ [0, 10, 0], atol=1e-12)
    assert not np.allclose(zxy, xzy)


def test_axis_rotations_are_right_handed() -> None:
    quarter = np.array([90.0])
    np.testing.assert_allclose(axis_rotations(0, quarter)[0] @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(axis_rotations(1, quarter)[0] @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(axis_rotations(2, quarter)[0] @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_position_channels_on_a_child_replace_its_offset() -> None:
    text = TWO_JOINTS.replace(
        "CHANNELS 3 Zrotation Xrotation Yrotation",
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ).replace(
        "1 2 3 0 0 0 0 0 0\n0 0 0 90 0 0 0 0 0\n0 0 0 0 0 90 90 0 0",
        "0 0 0 0 0 0 4 7 0 0 0 0\n0 0 0 0 0 0 0 10 0 0 0 0\n0 0 0 0 0 0 0 10 0 0 0 0",
    )
    motion = parse_bvh(text)
    p = motion.world_positions(["Chest"])
    np.testing.assert_allclose(p[0, 0], [4, 7, 0])  # the offset (0, 10, 0) is replaced
    np.testing.assert_allclose(motion.rest_positions()[1], [0, 10, 0])


def test_tabs_crlf_and_frame_time_without_leading_zero() -> None:
    text = TWO_JOINTS.replace("  ", "\t").replace("Frame Time: 0.04", "Frame Time:\t.04")
    motion = parse_bvh(text.replace("\n", "\r\n"))
    assert motion.fps == pytest.approx(25.0)
    np.testing.assert_allclose(motion.world_positions(), parse_bvh(TWO_JOINTS).world_positions())


def test_compact_layout_and_spaced_names() -> None:
    text = (
        "HIERARCHY\nROOT Bip01 Pelvis { OFFSET 0 0 0 CHANNELS 3 Xposition Yposition Zposition\n"
        "JOINT Bip01 L Thigh { OFFSET 1 0 0\nCHANNELS 1 Zrotation\nEnd Site { OFFSET 0 -2 0 } }\n"
        "}\nMOTION\nFrames: 1\nFrame Time: 0.5\n0 0 0 90\n\n"
    )
    motion = parse_bvh(text)
    assert motion.joint_names == ("Bip01 Pelvis", "Bip01 L Thigh", "Bip01 L Thigh:end_site")
    np.testing.assert_allclose(motion.world_positions()[0, 2], [3, 0, 0], atol=1e-12)


def test_several_end_sites_get_numbered_names() -> None:
    text = TWO_JOINTS.replace(
        "    End Site\n    {\n      OFFSET 0 5 0\n    }\n",
        "    End Site\n    {\n      OFFSET 0 5 0\n    }\n    End Site\n    { OFFSET 1 0 0 }\n",
    )
    assert parse_bvh(text).joint_names[-2:] == ("Chest:end_site", "Chest:end_site2")


def test_zero_frames_parse_to_an_empty_motion() -> None:
    text = TWO_JOINTS.split("Frames: 3")[0] + "Frames: 0\nFrame Time: 0.04\n"
    motion = parse_bvh(text)
    assert motion.motion.shape == (0, 9)
    assert motion.world_positions().shape == (0, 3, 3)


@pytest.mark.parametrize(
    ("broken", "message"),
    [
        (TWO_JOINTS.replace("0 0 0 0 0 90 90 0 0\n", ""), r"truncated: Frames: 3 but 2 frame"),
        (TWO_JOINTS + "0 0 0 0 0 0 0 0 0\n", r"longer than declared: Frames: 3 but 4"),
        (
            TWO_JOINTS.replace("0 0 0 90 0 0 0 0 0", "0 0 0 90 0 0 0 0"),
            r"line 20: a frame line has 8 values; expected 9",
        ),
        (
            TWO_JOINTS.replace("0 0 0 90 0 0 0 0 0", "0 0 0 90 0 x 0 0 0"),
            r"line 20: 'x' is not a number",
        ),
        (
            TWO_JOINTS.replace("0 0 0 90 0 0 0 0 0", "0 0 0 nan 0 0 0 0 0"),
            r"frame 1 of MOTION holds a non-finite value",
        ),
        (
            TWO_JOINTS.replace(
                "Zrotation Xrotation Yrotation\n  JOINT", "Zrotation Xrotation Wrotation\n  JOINT"
            ),
            r"line 5: joint 'Hips' has unknown channel 'Wrotation'",
        ),
        (
            TWO_JOINTS.replace("CHANNELS 3 Z", "CHANNELS 4 Z"),
            r"line 9: joint 'Chest' declares 4 channels but names 3",
        ),
        (
            TWO_JOINTS.replace("OFFSET 0 10 0", "OFFSET 0 ten 0"),
            r"line 8: OFFSET y of 'Chest' is 'ten'; expected a number",
        ),
        (
            TWO_JOINTS.replace("  JOINT Chest\n  {", "  JOINT Chest\n"),
            r"line 8: found 'OFFSET'; expected '\{' opening joint 'Chest' \(line 6\)",
        ),
        (TWO_JOINTS.replace("Frame Time: 0.04", "Frame Time: 0"), r"Frame Time is 0.0"),
        (TWO_JOINTS.replace("Frames: 3", "Frames: three"), r"line 17: .*expected \"Frames:"),
        (TWO_JOINTS.replace("MOTION", "MOTON"), r'no line "MOTION" found'),
        (
            TWO_JOINTS.replace("HIERARCHY", "HIERARCHIE"),
            r"found 'HIERARCHIE'; expected 'HIERARCHY'",
        ),
        (TWO_JOINTS.replace("}\nMOTION", "MOTION"), r"hierarchy ends at line 14; expected"),
        (TWO_JOINTS.replace("    End Site", "    Ende Site"), r"line 10: found 'Ende'"),
    ],
)
def test_malformed_files_name_the_line_and_what_was_expected(broken: str, message: str) -> None:
    with pytest.raises(BvhParseError, match=message):
        parse_bvh(broken)


def test_read_bvh_prefixes_the_path(tmp_path) -> None:
    path = tmp_path / "bad.bvh"
    path.write_text(TWO_JOINTS.replace("Frames: 3", "Frames: 5"))
    with pytest.raises(BvhParseError, match=r"bad\.bvh: MOTION is truncated"):
        read_bvh(path)


def test_motion_is_read_only_and_subsets_match() -> None:
    motion = parse_bvh(TWO_JOINTS)
    with pytest.raises(ValueError, match="read-only"):
        motion.motion[0, 0] = 1.0
    full = motion.world_positions()
    np.testing.assert_array_equal(
        motion.world_positions(["Chest:end_site"], frames=[2])[0, 0], full[2, 2]
    )
    with pytest.raises(KeyError, match="no joint named 'Neck'"):
        motion.world_positions(["Neck"])


@pytest.mark.parametrize(
    ("frame_time", "fps"),
    [
        (0.016667, 60.0),
        (0.0083333, 120.0),
        (0.008333, 120.0),
        (0.0333333, 30.0),
        (0.04, 25.0),
        (0.011, 1 / 0.011),  # 90.909 fps is not near a whole rate: kept as is
        (1 / 29.97, 29.97),  # NTSC rate kept
    ],
)
def test_nominal_fps_snaps_only_printing_precision(frame_time: float, fps: float) -> None:
    assert nominal_fps(frame_time) == pytest.approx(fps, rel=1e-12)
    text = TWO_JOINTS.replace("Frame Time: 0.04", f"Frame Time: {frame_time!r}")
    assert parse_bvh(text).fps == pytest.approx(fps, rel=1e-12)
