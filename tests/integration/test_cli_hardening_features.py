"""``demeanor features``: absurd coordinates are an error naming file and feature; clips that
begin with a calibration pose get a warning suggesting --drop-tpose."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from service.cli import main
from service.core.gait import FEATURE_NAMES, synthesize_walk


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["features", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _save(path: Path, frames: np.ndarray) -> Path:
    np.save(path, frames)
    return path


# ---- non-finite features (QA 12) ----


@pytest.mark.parametrize("fmt", ["json", "csv"])
def test_absurd_coordinates_are_an_error_naming_file_and_feature(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str
) -> None:
    fine = _save(tmp_path / "a_fine.npy", synthesize_walk(n_frames=60).frames)
    frames = synthesize_walk(n_frames=60).frames.copy()
    frames[10, 0, 0] = 1e200  # the root: its speed squared overflows to inf
    huge = _save(tmp_path / "b_huge.npy", frames)
    # Runs under filterwarnings=error: a numpy overflow RuntimeWarning would fail the test.
    code, out, err = _run(capsys, "--fps", "30", "--format", fmt, str(fine), str(huge))
    assert code == 2, err
    assert out == ""  # nothing half-written, no inf in a CSV
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("demeanor features: error: "), err
    assert str(huge) in lines[0] and "is not finite" in lines[0] and "1e+200" in lines[0]
    named = re.search(r"feature (\w+) is not finite", lines[0])
    assert named is not None and named.group(1) in FEATURE_NAMES, lines[0]


def test_large_but_finite_coordinates_still_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A walk in millimetres read as metres is absurd but finite: no error, finite numbers.
    frames = synthesize_walk(n_frames=60).frames * 1000.0
    path = _save(tmp_path / "mm.npy", frames)
    code, out, err = _run(capsys, "--fps", "30", str(path))
    assert code == 0, err
    values = json.loads(out)[0]["features"].values()
    assert all(np.isfinite(v) for v in values)


# ---- calibration frames at the start (QA 21) ----


def _jump_then_walk() -> np.ndarray:
    walk = synthesize_walk(n_frames=60).frames
    # The retargeted CMU clips' shape: one frame about 2 m away from where the walk starts.
    return np.concatenate([walk[:1] + np.array([2.0, 0.0, 0.0]), walk])


def test_a_leading_jump_warns_and_suggests_drop_tpose(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _save(tmp_path / "jump.npy", _jump_then_walk())
    code, out, err = _run(capsys, "--fps", "30", str(path))
    assert code == 0 and json.loads(out)[0]["frames"] == 61
    assert err.startswith(f"demeanor features: warning: {path}: the first 1 frame(s)"), err
    assert "--drop-tpose" in err and err.count("\n") == 1
    code, out, err = _run(capsys, "--fps", "30", "--drop-tpose", str(path))
    assert code == 0 and json.loads(out)[0]["frames"] == 60 and err == ""


def test_a_plain_walk_gives_no_warning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _save(tmp_path / "walk.npy", synthesize_walk(n_frames=60).frames)
    code, _, err = _run(capsys, "--fps", "30", str(path))
    assert code == 0 and err == ""


def test_the_real_t_pose_clips_are_the_ones_warned_about(
    shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = shared_data / "cmu_iclone"  # README: 007_04, 007_08, 007_12 start in a T-pose
    code, out, err = _run(capsys, "--format", "csv", str(folder))
    assert code == 0
    warned = sorted(Path(line.split(": ")[2]).name for line in err.strip().splitlines())
    assert warned == ["007_04.bvh", "007_08.bvh", "007_12.bvh"], err
    assert "inf" not in out
