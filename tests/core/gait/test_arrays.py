"""Joint arrays: .npy, .json and .csv round trips, reordering, units, fps rules and errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.core.gait import JOINT_NAMES, Gait, GaitValidationError
from service.core.gait.arrays import (
    CSV_COLUMNS,
    DEFAULT_FPS,
    JointArrayError,
    gait_from_json_obj,
    gait_to_json_obj,
    read_joint_array,
    write_joint_array,
)


@pytest.fixture
def gait() -> Gait:
    frames = np.random.default_rng(7).normal(size=(12, 16, 3))
    return Gait(frames=frames, fps=48.0, source="synthetic")


@pytest.mark.parametrize("suffix", [".json", ".csv"])
def test_round_trip_keeps_frames_and_fps_exactly(gait: Gait, tmp_path: Path, suffix: str) -> None:
    path = write_joint_array(gait, tmp_path / f"g{suffix}")
    back = read_joint_array(path)
    np.testing.assert_array_equal(back.frames, gait.frames)
    assert back.fps == 48.0
    assert back.source == str(path)
    assert back.metadata["fps_rule"] == "declared in the file"
    assert back.metadata["metres_per_unit"] == 1.0


def test_npy_round_trip_needs_fps_or_says_it_defaulted(gait: Gait, tmp_path: Path) -> None:
    path = write_joint_array(gait, tmp_path / "g.npy")
    default = read_joint_array(path)
    np.testing.assert_array_equal(default.frames, gait.frames)
    assert default.fps == DEFAULT_FPS
    assert default.metadata["fps_rule"] == "default 30 fps (none given)"
    assert read_joint_array(path, fps=48).fps == 48.0
    flat = tmp_path / "flat.npy"
    np.save(flat, np.asarray(gait.frames).reshape(12, 48).astype(np.float32))
    np.testing.assert_allclose(read_joint_array(flat).frames, gait.frames, rtol=1e-6)


def test_csv_layout_is_documented_columns(gait: Gait, tmp_path: Path) -> None:
    path = write_joint_array(gait, tmp_path / "g.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "# fps=48.0"
    assert lines[1].split(",")[:4] == ["root_x", "root_y", "root_z", "spine_x"]
    assert len(lines) == 2 + 12
    assert float(lines[2].split(",")[3]) == gait.frames[0, 1, 0]


def test_csv_without_header_or_fps_and_with_a_reordered_header(gait: Gait, tmp_path: Path) -> None:
    flat = np.asarray(gait.frames).reshape(12, 48)
    bare = tmp_path / "bare.csv"
    bare.write_text("\n".join(",".join(repr(v) for v in row) for row in flat.tolist()) + "\n")
    g = read_joint_array(bare)
    np.testing.assert_array_equal(g.frames, gait.frames)
    assert g.fps == DEFAULT_FPS and "default" in g.metadata["fps_rule"]
    order = np.random.default_rng(1).permutation(48)
    shuffled = tmp_path / "shuffled.csv"
    shuffled.write_text(
        "# fps=60, units=cm\n"
        + ",".join(CSV_COLUMNS[i] for i in order)
        + "\n"
        + "\n".join(",".join(repr(v) for v in row[order].tolist()) for row in flat)
    )
    g = read_joint_array(shuffled)
    np.testing.assert_allclose(g.frames, np.asarray(gait.frames) * 0.01, rtol=1e-15)
    assert g.fps == 60.0
    assert g.metadata["unit_rule"] == "declared in the file: cm"


def test_json_joint_names_reorder_and_units(gait: Gait) -> None:
    order = list(reversed(JOINT_NAMES))
    obj = {
        "fps": 25,
        "joints": np.asarray(gait.frames)[:, ::-1].tolist(),
        "joint_names": order,
        "units": "mm",
    }
    g = gait_from_json_obj(obj)
    np.testing.assert_allclose(g.frames, np.asarray(gait.frames) * 0.001, rtol=1e-15)
    assert g.metadata["unit_rule"] == "declared in the file: mm"
    # An explicit unit overrides the declared one.
    assert gait_from_json_obj(obj, units="m").metadata["metres_per_unit"] == 1.0
    assert gait_to_json_obj(gait)["joints"] == np.asarray(gait.frames).tolist()


@pytest.mark.parametrize(
    ("obj", "error", "message"),
    [
        ([1, 2], JointArrayError, "gait JSON is a list; expected an object"),
        ({"fps": 30}, JointArrayError, "has no 'joints'"),
        ({"joints": []}, JointArrayError, "has no 'fps'"),
        ({"fps": 30, "joints": [], "colour": 1}, JointArrayError, r"unknown keys \['colour'\]"),
        ({"fps": 30, "joints": [[[0, 0]] * 16] * 3}, GaitValidationError, r"shape \(3, 16, 2\)"),
        ({"fps": 30, "joints": [[["a", 0, 0]] * 16] * 3}, JointArrayError, "could not be read"),
        ({"fps": 0, "joints": [[[0, 0, 0]] * 16] * 3}, GaitValidationError, "fps is 0.0"),
        ({"fps": 30, "joints": [[[0, 0, 0]] * 16]}, GaitValidationError, "1 frame"),
        (
            {"fps": 30, "joints": [[[0, 0, 0]] * 16] * 2, "joint_names": ["root"] * 16},
            JointArrayError,
            "joint_names is",
        ),
        (
            {"fps": 30, "joints": [[[0, 0, 0]] * 16] * 2, "units": "auto"},
            JointArrayError,
            '"auto" is not allowed there',
        ),
        (
            {"fps": 30, "joints": [[[0, 0, 0]] * 16] * 2, "units": "parsec"},
            GaitValidationError,
            "units is 'parsec'",
        ),
    ],
)
def test_bad_json_objects(obj: object, error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=message):
        gait_from_json_obj(obj)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1,2,3\n", r"line 1 has 3 columns; expected 48"),
        ("# speed=3\n", r"line 1: comment '# speed=3'; expected '# fps=NUMBER'"),
        (",".join(["a"] * 48) + "\n", r"line 1 is a header \['a', 'a', 'a', 'a'\]"),
        ("\n" + ",".join(["0"] * 47 + ["x"]) + "\n", r"line 2: 'x' is not a number"),
        ("# fps=fast\n" + (",".join(["0"] * 48) + "\n") * 2, r"# fps='fast'; expected a number"),
        ("", r"0 frame"),
    ],
)
def test_bad_csv_files_name_the_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(GaitValidationError, match=message):
        read_joint_array(path)


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_joint_array(tmp_path / "absent.npy")
    with pytest.raises(JointArrayError, match=r"suffix '\.txt' is not a joint array"):
        read_joint_array(tmp_path / "x.txt")
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{fps: 1")
    with pytest.raises(JointArrayError, match=r"bad\.json: not valid JSON"):
        read_joint_array(bad_json)
    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.zeros((4, 15, 3)))
    with pytest.raises(JointArrayError, match=r"shape \(4, 15, 3\); expected \(frames, 16, 3\)"):
        read_joint_array(wrong)
    text = tmp_path / "text.npy"
    np.save(text, np.array(["a", "b"]))
    with pytest.raises(JointArrayError, match="dtype <U1; expected numbers"):
        read_joint_array(text)
    with pytest.raises(JointArrayError, match="cannot write suffix"):
        write_joint_array(Gait(frames=np.zeros((2, 16, 3)), fps=30.0), tmp_path / "g.xlsx")
