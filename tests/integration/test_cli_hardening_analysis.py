"""The analysis report counts item ratings under their name, and a study's unrated gaits are
listed and warned about instead of vanishing (QA 20)."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from service.cli import main
from service.config import get_settings
from service.core.analysis import ITEMS, analyze, ratings_from_rows, render_markdown
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.study import Answer, Dataset, Participant, Stimulus, Study, Trial


def _rows(rated: list[str], *, participants: int = 3, checks: int = 1) -> list[dict[str, Any]]:
    """Long-form rows: every participant rates every gait of ``rated``, then ``checks``
    attention-check trials (4 item ratings each)."""
    rng = np.random.default_rng(3)
    rows: list[dict[str, Any]] = []
    for p in range(participants):
        for gait in rated:
            for item in ITEMS:
                rows.append(
                    {"participant_id": f"p{p}", "gait_id": gait, "dataset": "A", "item": item,
                     "rating": int(rng.integers(1, 6)), "is_attention_check": False}
                )  # fmt: skip
        for _ in range(checks):
            for item in ITEMS:
                rows.append(
                    {"participant_id": f"p{p}", "gait_id": rated[0], "dataset": "A",
                     "item": item, "rating": 4, "is_attention_check": True,
                     "attention_passed": True}
                )  # fmt: skip
    return rows


def test_unrated_gaits_of_the_study_are_listed_and_warned_about() -> None:
    table = ratings_from_rows(_rows(["g1", "g2", "g3"]))
    expected = {"g1": "A", "g2": "A", "g3": "A", "g4": "A", "g5": "B"}
    result = analyze(table, splits=3, expected_gaits=expected)
    assert result.n_gaits == 3
    assert result.excluded_gaits == ("g4", "g5")
    [warning] = [w for w in result.warnings if "no ratings at all" in w]
    assert warning.startswith("2 of the study's 5 gaits have no ratings at all")
    assert "'A': 1" in warning and "'B': 1" in warning and "'g4', 'g5'" in warning
    # Without the study's list the table alone cannot know them (the old behaviour).
    plain = analyze(table, splits=3)
    assert plain.excluded_gaits == () and not any("no ratings at all" in w for w in plain.warnings)
    # Same labels either way: the unrated gaits change only the report.
    assert [g.to_json() for g in plain.gaits] == [g.to_json() for g in result.gaits]


def test_a_long_list_of_unrated_gaits_is_shortened_in_the_warning() -> None:
    table = ratings_from_rows(_rows(["g1", "g2", "g3"]))
    expected = {f"g{k}": "A" for k in range(1, 31)}
    result = analyze(table, splits=2, expected_gaits=expected)
    assert len(result.excluded_gaits) == 27
    [warning] = [w for w in result.warnings if "no ratings at all" in w]
    assert "and 17 more" in warning and "'g9'" not in warning  # sorted: g10, g11, ...


def test_the_report_counts_item_ratings_not_answers() -> None:
    table = ratings_from_rows(_rows(["g1", "g2", "g3"], participants=3, checks=2))
    result = analyze(table, splits=2, expected_gaits={"g1": "A", "g2": "A", "g3": "A", "g9": "A"})
    exclusions = result.to_json()["exclusions"]
    # 3 participants x 2 check trials x 4 items
    assert exclusions["ratings"]["attention_check_trials"] == 24
    assert exclusions["answers"] == exclusions["ratings"]
    text = render_markdown(result)
    assert "| Reason | Participants | Item ratings |" in text
    assert "Answers" not in text
    assert "Counts are item ratings: every trial gives four" in text
    assert "| Attention-check trials (never analysed) | - | 24 |" in text
    assert "Gaits left out (1): g9." in text


# ---- end to end: demeanor analyze --study ----


@pytest.fixture
def real_factory(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated_url)
    try:
        yield make_sessionmaker(engine)
    finally:
        engine.dispose()


def test_analyze_study_names_the_gaits_nobody_rated(
    migrated_url: str,
    real_factory: sessionmaker[Session],
    study_factory: Callable[..., str],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    slug = study_factory(real_factory, "unrated", datasets=(("A", 6, 3),), n_frames=30)
    rng = np.random.default_rng(11)
    with session_scope(real_factory) as session:
        study = session.scalars(select(Study).where(Study.slug == slug)).one()
        stimuli = session.execute(
            select(Stimulus.id, Stimulus.gait_id, Dataset.id)
            .join(Dataset, Dataset.id == Stimulus.dataset_id)
            .where(Stimulus.study_id == study.id)
            .order_by(Stimulus.gait_id)
        ).all()
        for j in range(3):  # everyone sees the first three gaits only
            person = Participant(
                study_id=study.id, dataset_id=stimuli[0][2], platform="direct", worker_id=f"w{j}"
            )
            session.add(person)
            session.flush()
            for position, (stimulus_id, _gait, _ds) in enumerate(stimuli[:3]):
                trial = Trial(participant_id=person.id, position=position, stimulus_id=stimulus_id)
                session.add(trial)
                session.flush()
                ratings = {item: int(rng.integers(1, 6)) for item in ITEMS}
                session.add(
                    Answer(trial_id=trial.id, participant_id=person.id, ratings=ratings,
                           watched_ms=2500)
                )  # fmt: skip
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", migrated_url)
    get_settings.cache_clear()
    try:
        code = main(["analyze", "--study", slug, "--splits", "3"])
        out = capsys.readouterr()
    finally:
        get_settings.cache_clear()
    assert code == 0, out.err
    printed = json.loads(out.out)
    unrated = [gait for _id, gait, _ds in stimuli[3:]]
    assert printed["n_gaits"] == 3
    assert printed["excluded_gaits"] == sorted(unrated)
    assert any("3 of the study's 6 gaits have no ratings at all" in w for w in printed["warnings"])
    assert "3 of the study's 6 gaits have no ratings at all" in out.err
