"""Exclusion rules: attention checks, too-fast answers, straight-lining, and their counts."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from service.core.analysis import ExclusionRules, apply_exclusions, ratings_from_rows


def trial(
    participant: str, gait: str, values: tuple[int, int, int, int], **extra: Any
) -> list[dict[str, Any]]:
    items = ("submissive", "withdrawn", "dominant", "confident")
    return [
        {"participant_id": participant, "gait_id": gait, "dataset": "d", "item": item,
         "rating": value, **extra}
        for item, value in zip(items, values, strict=True)
    ]  # fmt: skip


def rows_for_all_cases() -> list[dict[str, Any]]:
    ok = {"is_attention_check": False, "attention_passed": None, "watched_ms": 4000}
    rows = []
    # good: answers sensibly, passes the check
    rows += trial("good", "g1", (1, 2, 5, 4), **ok) + trial("good", "g2", (4, 4, 2, 1), **ok)
    rows += trial("good", "chk", (1, 1, 1, 1), is_attention_check=True, attention_passed=True,
                  watched_ms=4000)  # fmt: skip
    # inattentive: fails the check
    rows += trial("inattentive", "g1", (2, 2, 4, 4), **ok) + trial(
        "inattentive", "g2", (3, 3, 3, 2), **ok
    )
    rows += trial("inattentive", "chk", (5, 5, 5, 5), is_attention_check=True,
                  attention_passed=False, watched_ms=4000)  # fmt: skip
    # liner: 3 everywhere, 8 answers
    rows += trial("liner", "g1", (3, 3, 3, 3), **ok) + trial("liner", "g2", (3, 3, 3, 3), **ok)
    # rusher: both trials in 200 ms
    fast = {**ok, "watched_ms": 200}
    rows += trial("rusher", "g1", (1, 1, 5, 5), **fast) + trial(
        "rusher", "g2", (5, 5, 1, 1), **fast
    )
    # hasty: one of three trials fast (a third, below the 50 % share): only that trial goes
    rows += trial("hasty", "g1", (1, 2, 4, 5), **ok) + trial("hasty", "g2", (5, 4, 2, 1), **fast)
    rows += trial("hasty", "g3", (2, 2, 4, 4), **ok)
    return rows


def test_each_rule_and_its_counts() -> None:
    table = ratings_from_rows(rows_for_all_cases())
    keep, report = apply_exclusions(table)
    kept_people = {table.participant_ids[p] for p in np.unique(table.participant[keep])}
    assert kept_people == {"good", "hasty"}
    assert report.participants_failed_attention == 1
    assert report.participants_straight_lining == 1
    assert report.participants_too_fast == 1
    assert report.answers_attention_check == 8  # two check trials x 4 items
    assert report.answers_of_excluded_participants == 8 + 8 + 8  # inattentive, liner, rusher
    assert report.answers_too_fast == 4  # hasty's g2
    assert int(keep.sum()) == table.n_answers - report.answers_excluded == 8 + 8
    hasty = table.participant_ids.index("hasty")
    hasty_gaits = {table.gait_ids[g] for g in table.gait[keep & (table.participant == hasty)]}
    assert hasty_gaits == {"g1", "g3"}
    as_json = report.to_json()
    assert as_json["participants"] == {
        "failed_attention_check": 1, "straight_lining": 1, "too_fast": 1, "total": 3,
    }  # fmt: skip
    assert as_json["answers"]["total"] == report.answers_excluded == 36
    assert as_json["rules"]["min_watched_ms"] == 1000.0


def test_no_rules_keep_all_but_attention_check_trials() -> None:
    table = ratings_from_rows(rows_for_all_cases())
    keep, report = apply_exclusions(table, ExclusionRules.none())
    assert int(keep.sum()) == table.n_answers - 8
    assert report.participants_excluded == 0 and report.answers_excluded == 8


def test_straight_lining_needs_enough_answers() -> None:
    one_trial = ratings_from_rows(trial("p", "g1", (3, 3, 3, 3)) + trial("q", "g1", (1, 1, 5, 5)))
    keep, report = apply_exclusions(one_trial)
    assert keep.all() and report.participants_straight_lining == 0
    keep, report = apply_exclusions(one_trial, ExclusionRules(straight_lining_min_answers=4))
    assert report.participants_straight_lining == 1 and int(keep.sum()) == 4


def test_answers_faster_than_the_clip() -> None:
    rows = trial("p", "long", (1, 2, 4, 5), watched_ms=2500) + trial(
        "p", "short", (2, 2, 4, 4), watched_ms=2500
    )
    table = ratings_from_rows(rows)
    clips = {"long": 3000.0, "short": 2000.0}
    keep, report = apply_exclusions(table, ExclusionRules(max_fast_share=1.0), clip_ms=clips)
    assert {table.gait_ids[g] for g in table.gait[keep]} == {"short"}
    assert report.answers_too_fast == 4
    # Without clip durations only the absolute threshold applies (2.5 s is enough).
    keep, _ = apply_exclusions(table)
    assert keep.all()


def test_unknown_watch_time_is_never_too_fast() -> None:
    table = ratings_from_rows(trial("p", "g", (1, 2, 4, 5), watched_ms=None))
    keep, report = apply_exclusions(table)
    assert keep.all() and report.answers_too_fast == 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"min_watched_ms": -1.0}, "min_watched_ms is -1.0; expected >= 0 or None"),
        ({"max_fast_share": 1.5}, "max_fast_share is 1.5; expected 0..1"),
        ({"straight_lining_min_answers": 1}, "straight_lining_min_answers is 1; expected >= 2"),
        ({"min_watched_fraction": float("nan")}, "min_watched_fraction is nan"),
    ],
)
def test_rules_are_validated(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ExclusionRules(**kwargs)
