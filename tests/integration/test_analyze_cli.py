"""``demeanor analyze`` end to end: a responses CSV, and a study in the database."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from service.cli import main
from service.core.analysis import ITEMS, analyze, read_responses_csv
from tests.core.analysis.synthetic_ratings import latent_table


def write_responses(path: Path, *, n_participants: int = 400, seed: int = 0) -> Path:
    table, _ = latent_table(n_participants=n_participants, seed=seed)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["participant_id", "gait_id", "dataset", "item", "rating", "watched_ms"])
        for p, g, i, r in zip(table.participant, table.gait, table.item, table.rating, strict=True):
            gait_id = table.gait_ids[g]
            writer.writerow(
                [table.participant_ids[p], gait_id, table.gait_datasets[g], ITEMS[i], r, 3000]
            )
    return path


def test_json_from_a_responses_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_responses(tmp_path / "responses.csv")
    code = main(["analyze", "--responses", str(path), "--splits", "7", "--seed", "3"])
    out = capsys.readouterr()
    assert code == 0, out.err
    printed = json.loads(out.out)
    expected = analyze(read_responses_csv(path), splits=7, seed=3).to_json()
    assert printed == expected
    assert printed["n_gaits"] == 179 and printed["split_half"]["splits"] == 7


def test_paper_weights_and_markdown(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_responses(tmp_path / "responses.csv")
    assert main(["analyze", "--responses", str(path), "--weights", "paper", "--splits", "3",
                 "--format", "markdown"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert text.startswith("# Perception analysis")
    assert "score weights: paper" in text
    assert "| Submissive | 1.00 |" in text


def test_exclusion_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_responses(tmp_path / "responses.csv")
    # Every answer was watched for 3 s: a 5 s threshold makes every participant too fast.
    assert main(["analyze", "--responses", str(path), "--min-watched-ms", "5000"]) == 2
    assert "0 gait(s) have ratings for all four items" in capsys.readouterr().err
    assert main(["analyze", "--responses", str(path), "--min-watched-ms", "5000",
                 "--no-exclusions", "--splits", "2"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["exclusions"]["answers"]["total"] == 0


def test_bad_input_exits_2_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("participant_id,gait_id,dataset,item,rating\np,g,d,bossy,3\n")
    assert main(["analyze", "--responses", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "demeanor analyze: error:" in err and "line 2: column 'item' is 'bossy'" in err
    assert main(["analyze", "--responses", str(tmp_path / "missing.csv")]) == 2
    assert "missing.csv" in capsys.readouterr().err
    assert main(["analyze", "--responses", str(bad), "--splits", "0"]) == 2
    assert "--splits is 0" in capsys.readouterr().err


def test_source_is_required(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["analyze"])
    assert "one of the arguments --study --responses is required" in capsys.readouterr().err
