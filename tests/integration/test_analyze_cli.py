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


@pytest.fixture
def rated_study_in_db(migrated_url: str, tmp_path: Path) -> tuple[str, Path]:
    """A study whose answers are written straight into the database, and the same answers as a
    responses CSV written independently (not through the export), for comparison."""
    import secrets

    import numpy as np
    from sqlalchemy import select

    from service.db.engine import make_engine, make_sessionmaker, session_scope
    from service.db.models.study import Answer, Dataset, Participant, Stimulus, Study, Trial
    from tests.integration.ml_support import seed_small_study

    slug = f"analyze-{secrets.token_hex(4)}"
    engine = make_engine(migrated_url)
    factory = make_sessionmaker(engine)
    seed_small_study(factory, slug, datasets=(("CMU", 6, 3), ("BML", 8, 4)), n_frames=30)
    rng = np.random.default_rng(7)
    csv_rows: list[list[object]] = []
    with session_scope(factory) as session:
        study = session.scalars(select(Study).where(Study.slug == slug)).one()
        stimuli = session.execute(
            select(Stimulus.id, Stimulus.gait_id, Dataset.id, Dataset.name)
            .join(Dataset, Dataset.id == Stimulus.dataset_id)
            .where(Stimulus.study_id == study.id)
        ).all()
        by_dataset: dict[str, list[tuple[int, str, int]]] = {}
        for stimulus_id, gait_id, dataset_id, dataset in stimuli:
            by_dataset.setdefault(dataset, []).append((stimulus_id, gait_id, dataset_id))
        for j in range(16):
            dataset = ("CMU", "BML")[j % 2]
            pool = by_dataset[dataset]
            person = Participant(
                study_id=study.id, dataset_id=pool[0][2], platform="direct", worker_id=f"w{j}"
            )
            session.add(person)
            session.flush()
            shown = rng.choice(len(pool), size=3 if dataset == "CMU" else 4, replace=False)
            for position, k in enumerate(shown.tolist()):
                stimulus_id, gait_id, _ = pool[k]
                ratings = {item: int(rng.integers(1, 6)) for item in ITEMS}
                trial = Trial(participant_id=person.id, position=position, stimulus_id=stimulus_id)
                session.add(trial)
                session.flush()
                session.add(
                    Answer(trial_id=trial.id, participant_id=person.id, ratings=ratings,
                           watched_ms=2500)
                )  # fmt: skip
                for item in ITEMS:
                    csv_rows.append([f"w{j}", gait_id, dataset, item, ratings[item], j == 0])
            # Participant 0 fails the attention check: the analysis must drop all its answers.
            check = Trial(participant_id=person.id, position=len(shown), stimulus_id=pool[0][0],
                          kind="attention_check")  # fmt: skip
            session.add(check)
            session.flush()
            session.add(
                Answer(trial_id=check.id, participant_id=person.id, watched_ms=2500,
                       ratings=dict.fromkeys(ITEMS, 4), attention_passed=j != 0)
            )  # fmt: skip
    engine.dispose()
    path = tmp_path / "same_answers.csv"
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["participant_id", "gait_id", "dataset", "item", "rating"])
        writer.writerows(row[:5] for row in csv_rows if not row[5])  # without participant 0
    return slug, path


@pytest.mark.parametrize("fmt", ["json", "markdown"])
def test_analyze_a_study_in_the_database(
    rated_study_in_db: tuple[str, Path],
    migrated_url: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    fmt: str,
) -> None:
    from service.config import get_settings

    slug, same_answers = rated_study_in_db
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", migrated_url)
    get_settings.cache_clear()
    try:
        code = main(["analyze", "--study", slug, "--splits", "5", "--format", fmt])
        out = capsys.readouterr()
        assert code == 0, out.err
        expected = analyze(read_responses_csv(same_answers), splits=5)
        if fmt == "markdown":
            assert f"{expected.n_gaits} gaits, {expected.n_participants} participants" in out.out
            return
        printed = json.loads(out.out)
        reference = expected.to_json()
        assert printed["n_participants"] == 15 and printed["n_gaits"] == reference["n_gaits"]
        assert printed["n_ratings"] == reference["n_ratings"]
        for item in ITEMS:
            assert printed["correlations"][item] == pytest.approx(reference["correlations"][item])
        assert printed["pca"]["explained_variance_ratio"] == pytest.approx(
            reference["pca"]["explained_variance_ratio"]
        )
        assert printed["pca"]["loadings"] == pytest.approx(reference["pca"]["loadings"])
        assert printed["label_distribution"] == reference["label_distribution"]
        # Participant ids differ (database id vs worker id), so the splits differ; labels not.
        assert [{k: g[k] for k in ("gait_id", "n_raters", "level5")} for g in printed["gaits"]] == [
            {k: g[k] for k in ("gait_id", "n_raters", "level5")} for g in reference["gaits"]
        ]
        assert printed["exclusions"]["participants"]["failed_attention_check"] == 1
        assert printed["exclusions"]["answers"]["attention_check_trials"] == 16 * 4

        assert main(["analyze", "--study", "no-such-study"]) == 2
        assert "no-such-study" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()
