"""Item definitions, rating validation and attention-check scoring."""

from __future__ import annotations

import pytest

from service.core.study.design import (
    DEFAULT_ITEMS,
    AttentionCheck,
    Item,
    attention_passed,
    default_attention_check,
    items_from_json,
    validate_ratings,
)

FULL = {"submissive": 1, "withdrawn": 2, "dominant": 5, "confident": 4}


def test_default_items_are_the_papers_four_adjectives_in_order() -> None:
    assert [i.name for i in DEFAULT_ITEMS] == ["submissive", "withdrawn", "dominant", "confident"]
    assert all((i.lo, i.hi) == (1, 5) for i in DEFAULT_ITEMS)


def test_items_round_trip_through_json() -> None:
    data = [item.to_json() for item in DEFAULT_ITEMS]
    assert items_from_json(data) == DEFAULT_ITEMS


def test_items_from_json_refuses_duplicates_and_empty() -> None:
    with pytest.raises(ValueError, match="unique"):
        items_from_json([{"name": "a"}, {"name": "a"}])
    with pytest.raises(ValueError, match="at least one item"):
        items_from_json([])


def test_item_validation_names_the_problem() -> None:
    with pytest.raises(ValueError, match="identifier"):
        Item("not valid", "x")
    with pytest.raises(ValueError, match="kind 'slider'"):
        Item("a", "A", kind="slider")
    with pytest.raises(ValueError, match="3 anchors for a scale of 5"):
        Item("a", "A", anchors=("x", "y", "z"))


def test_validate_ratings_accepts_a_complete_answer_in_item_order() -> None:
    shuffled = dict(reversed(list(FULL.items())))
    assert list(validate_ratings(DEFAULT_ITEMS, shuffled)) == list(FULL)


@pytest.mark.parametrize(
    ("ratings", "message"),
    [
        ({**FULL, "happy": 3}, r"unknown items \['happy'\]"),
        ({k: v for k, v in FULL.items() if k != "dominant"}, r"missing items \['dominant'\]"),
        ({**FULL, "dominant": 6}, r"ratings.dominant is 6; allowed: 1..5"),
        ({**FULL, "dominant": 0}, r"ratings.dominant is 0"),
        ({**FULL, "dominant": True}, r"ratings.dominant is True; expected an integer"),
        ({**FULL, "dominant": 3.0}, r"ratings.dominant is 3.0"),
        ({**FULL, "dominant": "3"}, r"ratings.dominant is '3'"),
    ],
)
def test_validate_ratings_refuses_with_the_field_named(ratings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        validate_ratings(DEFAULT_ITEMS, ratings)


def test_default_attention_check_asks_for_agree_everywhere() -> None:
    check = default_attention_check()
    assert "'Agree'" in check.instruction
    assert dict(check.expected) == dict.fromkeys(FULL, 4)


def test_attention_passed_requires_every_expected_value() -> None:
    check = AttentionCheck("choose 4", {"dominant": 4, "confident": 4})
    assert attention_passed(check.expected, {**FULL, "dominant": 4, "confident": 4})
    assert not attention_passed(check.expected, {**FULL, "dominant": 4, "confident": 5})
