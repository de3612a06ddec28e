"""``demeanor features`` on real BVH files and on joint arrays, JSON and CSV."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest

from service.cli import main
from service.core.gait import FEATURE_NAMES, compute_features, load_gait, synthesize_walk

BANDAI_1 = "bandai_namco/dataset-1"


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["features", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_json_for_files_and_a_folder(shared_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = shared_data / "cmu_iclone"
    single = shared_data / BANDAI_1 / "dataset-1_walk_proud_001.bvh"
    code, out, _ = _run(capsys, str(single), str(folder))
    assert code == 0
    payload = json.loads(out)
    expected_files = [str(single), *sorted(str(p) for p in folder.glob("*.bvh"))]
    assert [item["file"] for item in payload] == expected_files
    first = payload[0]
    assert set(first) == {"file", "fps", "frames", "features"}
    assert list(first["features"]) == list(FEATURE_NAMES)
    assert first["frames"] == 331  # labels.csv
    assert first["fps"] == pytest.approx(30.0, rel=1e-5)
    reference = compute_features(load_gait(single))
    np.testing.assert_allclose(list(first["features"].values()), reference, rtol=1e-12)
    for item in payload:
        assert all(np.isfinite(v) for v in item["features"].values())


def test_csv_columns_and_values(shared_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = sorted((shared_data / BANDAI_1).glob("dataset-1_walk_normal_*.bvh"))
    code, out, _ = _run(capsys, "--format", "csv", *map(str, files))
    assert code == 0
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["file", "fps", "frames", *FEATURE_NAMES]
    assert [r[0] for r in rows[1:]] == [str(f) for f in files]
    assert [int(r[2]) for r in rows[1:]] == [195, 31]
    values = np.array([[float(x) for x in r[3:]] for r in rows[1:]])
    np.testing.assert_allclose(values[1], compute_features(load_gait(files[1])), rtol=1e-12)


def test_csv_neutralises_formula_like_file_names(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    gait = synthesize_walk(n_frames=40)
    for name in ("=HYPERLINK(1).json", "-2+3.json", "@sum.json", "plain.json"):
        (tmp_path / name).write_text(json.dumps({"fps": 30, "joints": gait.frames.tolist()}))
    monkeypatch.chdir(tmp_path)
    code, out, _ = _run(
        capsys,
        "--format",
        "csv",
        "--",
        "=HYPERLINK(1).json",
        "-2+3.json",
        "@sum.json",
        "plain.json",
    )
    assert code == 0
    cells = [r[0] for r in list(csv.reader(io.StringIO(out)))[1:]]
    assert cells == ["'=HYPERLINK(1).json", "'-2+3.json", "'@sum.json", "plain.json"]


def test_units_and_output_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gait = synthesize_walk(n_frames=90)
    cm = tmp_path / "walk_cm.npy"
    np.save(cm, gait.frames * 100.0)
    target = tmp_path / "out.json"
    code, out, _ = _run(capsys, str(cm), "--units", "cm", "--fps", "30", "-o", str(target))
    assert code == 0 and out == ""
    [item] = json.loads(target.read_text())
    np.testing.assert_allclose(
        list(item["features"].values()), compute_features(gait), rtol=1e-9, atol=1e-12
    )
    code, out, _ = _run(capsys, str(cm), "--units", "0.01", "--fps", "30")
    assert code == 0
    assert json.loads(out)[0]["features"] == pytest.approx(item["features"], rel=1e-9)


def test_cleanup_flags_reach_the_loader(
    shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    take = shared_data / "cmu_iclone" / "007_08.bvh"  # frame 0 is a T-pose 2 m from the walk
    _, raw, _ = _run(capsys, str(take))
    _, cleaned, _ = _run(capsys, str(take), "--drop-tpose")
    assert json.loads(cleaned)[0]["frames"] == json.loads(raw)[0]["frames"] - 1


def test_errors_name_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n")
    code, out, err = _run(capsys, str(broken))
    assert code == 2 and out == ""
    assert str(broken) in err
    code, _, err = _run(capsys, str(tmp_path / "missing.bvh"))
    assert code == 2 and "missing.bvh" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = _run(capsys, str(empty))
    assert code == 2 and "no gait files" in err


def test_bad_units_are_refused_by_the_parser(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["features", "x.bvh", "--units", "-3"])
    assert exit_info.value.code == 2
    assert "positive" in capsys.readouterr().err
