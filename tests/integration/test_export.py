"""The CSV exports read back with the csv module, and through the ``demeanor export`` command."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Iterator
from datetime import datetime
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from service.cli import main
from service.commands.export import EXPORTERS, export_csv
from service.config import get_settings
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.repositories.exports import (
    PARTICIPANT_COLUMNS,
    RESPONSE_COLUMNS,
    iter_response_rows,
)
from service.studies import sessions
from service.studies.sessions import AnswerIn, SignUp

CONTRACT_COLUMNS = [
    "participant_id", "gait_id", "dataset", "item", "rating", "trial_id", "trial_position",
    "is_attention_check", "attention_passed", "watched_ms", "answered_at", "platform",
    "worker_id",
]
RATINGS = {"submissive": 1, "withdrawn": 2, "dominant": 4, "confident": 5}
AGREE = dict.fromkeys(RATINGS, 4)


@pytest.fixture
def factory(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated_url)
    try:
        yield make_sessionmaker(engine)
    finally:
        engine.dispose()


@pytest.fixture
def taken(factory: sessionmaker[Session], study_factory: Callable[..., str]) -> str:
    """A study with three participants: two completed (one failing the check), one halfway."""
    slug = study_factory(factory, "export", datasets=(("A", 6, 2), ("B", 4, 2)))
    workers = ["=HYPERLINK(\"http://x\")", "-5+3", "@me"]
    for index, worker in enumerate(workers):
        with session_scope(factory) as db:
            view = sessions.start_session(db, slug, SignUp("prolific", worker), seed=index)
            assert view.token is not None
            sessions.record_demographics(db, view.token, gender="female", age=30 + index)
            trials = view.trials if index < 2 else view.trials[:1]
            for trial in trials:
                answer = RATINGS
                if trial.kind == "attention_check":
                    answer = AGREE if index == 0 else RATINGS
                sessions.submit_answer(db, view.token, trial.id, AnswerIn(answer, 1200 + index))
            if index < 2:
                sessions.complete_session(db, view.token)
    return slug


def _read(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def test_response_rows_follow_the_contract_order(
    factory: sessionmaker[Session], taken: str
) -> None:
    assert list(RESPONSE_COLUMNS) == CONTRACT_COLUMNS
    with factory() as db:
        rows = list(iter_response_rows(db, taken))
    assert all(list(row) == CONTRACT_COLUMNS for row in rows)
    # 2 participants x 3 trials (2 ratings + 1 check) + 1 participant x 1 trial, 4 items each.
    assert len(rows) == (2 * 3 + 1) * 4
    assert {row["item"] for row in rows} == set(RATINGS)


def test_responses_csv_reads_back_typed_and_neutralised(
    migrated_url: str, taken: str
) -> None:
    out = io.StringIO()
    written = export_csv(migrated_url, "responses", taken, out)
    text = out.getvalue()
    rows = _read(text)
    assert written == len(rows) == 28
    assert text.splitlines()[0] == ",".join(CONTRACT_COLUMNS)
    for row in rows:
        assert 1 <= int(row["rating"]) <= 5
        assert row["is_attention_check"] in {"true", "false"}
        assert datetime.fromisoformat(row["answered_at"]).utcoffset() is not None
        assert int(row["watched_ms"]) >= 1200
        assert row["platform"] == "prolific"
    workers = {row["worker_id"] for row in rows}
    assert workers == {"'=HYPERLINK(\"http://x\")", "'-5+3", "'@me"}
    checks = [r for r in rows if r["is_attention_check"] == "true"]
    assert {r["attention_passed"] for r in checks} == {"true", "false"}
    assert {r["attention_passed"] for r in rows if r["is_attention_check"] == "false"} == {""}
    ratings = {(r["participant_id"], r["trial_id"], r["item"]): int(r["rating"]) for r in rows}
    assert len(ratings) == len(rows)  # each answer's item exactly once


def test_participants_csv_has_status_attention_and_demographics(
    migrated_url: str, taken: str
) -> None:
    out = io.StringIO()
    export_csv(migrated_url, "participants", taken, out)
    rows = _read(out.getvalue())
    assert list(rows[0]) == list(PARTICIPANT_COLUMNS)
    assert [r["status"] for r in rows] == ["completed", "completed", "in_progress"]
    assert [r["n_trials"] for r in rows] == ["3", "3", "3"]
    assert [r["n_answered"] for r in rows] == ["3", "3", "1"]
    assert [r["attention_checks_passed"] for r in rows[:2]] == ["1", "0"]
    assert [r["age"] for r in rows] == ["30", "31", "32"]
    assert rows[0]["worker_id"].startswith("'=")
    assert rows[0]["completed_at"] and rows[2]["completed_at"] == ""
    assert rows[0]["total_watched_ms"] == str(3 * 1200)


def test_export_command_writes_a_file_and_refuses_unknown_studies(
    migrated_url: str, taken: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", migrated_url)
    get_settings.cache_clear()
    try:
        target = tmp_path / "responses.csv"
        assert main(["export", "responses", "--study", taken, "-o", str(target)]) == 0
        with target.open(newline="", encoding="utf-8") as handle:
            assert len(list(csv.DictReader(handle))) == 28
        assert main(["export", "participants", "--study", taken]) == 0
        assert len(_read(capsys.readouterr().out)) == 3
        assert main(["export", "responses", "--study", "no-such-study"]) == 2
        assert "no study with slug 'no-such-study'" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()


def test_exporters_are_a_dispatch_table() -> None:
    assert {"responses", "participants"} <= set(EXPORTERS)
    with pytest.raises(ValueError, match="export kind 'nope' is unknown"):
        export_csv("sqlite://", "nope", "x", io.StringIO())


def test_the_responses_export_is_an_input_the_analysis_reads(
    migrated_url: str, taken: str, tmp_path: Path
) -> None:
    """INTERFACES.md: the responses CSV is an accepted input to ``analyze``."""
    from service.core.analysis.responses_csv import read_responses_csv

    target = tmp_path / "responses.csv"
    with target.open("w", encoding="utf-8", newline="") as out:
        export_csv(migrated_url, "responses", taken, out)
    table = read_responses_csv(target)
    assert table.n_participants == 3
    # 7 answers (2 x 3 trials + 1) of 4 items; the 2 attention checks stay flagged.
    assert table.n_answers == 7 * 4
    assert int(table.attention_check_mask().sum()) == 2 * 4


@pytest.mark.parametrize("text", ["=1+1", "+1", "-1", "@SUM(A1)", "\tx", "\rx"])
def test_formula_like_text_gets_an_apostrophe(text: str) -> None:
    from service.csv_safety import format_cell, neutralise

    assert neutralise(text) == "'" + text
    assert format_cell(text) == "'" + text


def test_numbers_bools_none_and_plain_text_are_left_as_they_are() -> None:
    from service.csv_safety import format_cell

    assert format_cell(-5) == -5 and format_cell(-0.5) == -0.5
    assert format_cell(True) == "true" and format_cell(None) == ""
    assert format_cell("a=b") == "a=b"


def test_csv_lines_stream_one_line_per_row_and_round_trip() -> None:
    from service.csv_safety import csv_lines

    rows = [{"a": 'quote " and, comma', "b": "line\nbreak"}, {"a": "=cmd", "b": None}]
    lines = list(csv_lines(["a", "b"], iter(rows)))
    assert len(lines) == 3 and all(line.endswith("\r\n") for line in lines)
    back = list(csv.DictReader(io.StringIO("".join(lines))))
    assert back == [{"a": 'quote " and, comma', "b": "line\nbreak"}, {"a": "'=cmd", "b": ""}]
