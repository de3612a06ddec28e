"""What a study asks: item definitions, attention checks and rating validation (pure).

The paper's perception study (Randhavane et al., section 4.1; METHOD.md section 2) rates each gait
on four adjectives, *submissive, withdrawn, dominant, confident*, from 1 "strongly disagree" to
5 "strongly agree". Items are data here, so a study can relabel them and later study kinds
(ROADMAP item 2) can ask other questions.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = [
    "DEFAULT_ANCHORS",
    "DEFAULT_ITEMS",
    "AttentionCheck",
    "Item",
    "attention_passed",
    "default_attention_check",
    "items_from_json",
    "validate_ratings",
]

DEFAULT_ANCHORS: tuple[str, ...] = (
    "Strongly disagree",
    "Disagree",
    "Neither agree nor disagree",
    "Agree",
    "Strongly agree",
)


@dataclass(frozen=True)
class Item:
    """One question of a trial: a Likert item ``name`` answered with an integer in [lo, hi].

    ``label`` is what the participant reads; ``anchors`` label each point of the scale.
    """

    name: str
    label: str
    kind: str = "likert"
    lo: int = 1
    hi: int = 5
    anchors: tuple[str, ...] = DEFAULT_ANCHORS

    def __post_init__(self) -> None:
        if not self.name or not self.name.isidentifier():
            raise ValueError(f"item name {self.name!r} must be a non-empty identifier")
        if self.kind != "likert":
            raise ValueError(f"item {self.name!r} has kind {self.kind!r}; allowed: 'likert'")
        if self.lo >= self.hi:
            raise ValueError(f"item {self.name!r} has scale [{self.lo}, {self.hi}]; need lo < hi")
        if self.anchors and len(self.anchors) != self.hi - self.lo + 1:
            raise ValueError(
                f"item {self.name!r} has {len(self.anchors)} anchors for a scale of "
                f"{self.hi - self.lo + 1} points"
            )

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["anchors"] = list(self.anchors)
        return data


DEFAULT_ITEMS: tuple[Item, ...] = (
    Item("submissive", "Submissive"),
    Item("withdrawn", "Withdrawn"),
    Item("dominant", "Dominant"),
    Item("confident", "Confident"),
)


def items_from_json(data: Sequence[Mapping[str, Any]]) -> tuple[Item, ...]:
    """Rebuild items stored as JSON (``Item.to_json`` output); names must be unique."""
    items = tuple(
        Item(
            name=str(d["name"]),
            label=str(d.get("label", d["name"])),
            kind=str(d.get("kind", "likert")),
            lo=int(d.get("lo", 1)),
            hi=int(d.get("hi", 5)),
            anchors=tuple(d.get("anchors", DEFAULT_ANCHORS)),
        )
        for d in data
    )
    names = [item.name for item in items]
    if len(set(names)) != len(names):
        raise ValueError(f"item names must be unique; received {names}")
    if not items:
        raise ValueError("a study needs at least one item")
    return items


@dataclass(frozen=True)
class AttentionCheck:
    """An instructed-response trial: ``instruction`` shown with a clip, ``expected`` answers."""

    instruction: str
    expected: Mapping[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"instruction": self.instruction, "expected": dict(self.expected)}


def default_attention_check(items: Sequence[Item] = DEFAULT_ITEMS) -> AttentionCheck:
    """"For this clip, choose 'Agree' for every item" (the point one below the top)."""
    expected = {item.name: item.hi - 1 for item in items}
    first = items[0]
    anchor = first.anchors[first.hi - 1 - first.lo] if first.anchors else str(first.hi - 1)
    return AttentionCheck(
        instruction=f"Attention check: for this clip, choose '{anchor}' for every item.",
        expected=expected,
    )


def validate_ratings(items: Sequence[Item], ratings: Mapping[str, object]) -> dict[str, int]:
    """Check that ``ratings`` answers exactly ``items``, each an integer within its scale.

    Returns the ratings in item order. Raises ``ValueError`` naming the first offending item and
    what is allowed. ``bool`` is refused (it is an ``int`` subclass in Python).
    """
    names = [item.name for item in items]
    unknown = sorted(set(ratings) - set(names))
    if unknown:
        raise ValueError(f"ratings has unknown items {unknown}; allowed: {names}")
    missing = [name for name in names if name not in ratings]
    if missing:
        raise ValueError(f"ratings is missing items {missing}; every one of {names} is required")
    clean: dict[str, int] = {}
    for item in items:
        value = ratings[item.name]
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(
                f"ratings.{item.name} is {value!r}; expected an integer {item.lo}..{item.hi}"
            )
        if not item.lo <= value <= item.hi:
            raise ValueError(
                f"ratings.{item.name} is {value}; allowed: {item.lo}..{item.hi}"
            )
        clean[item.name] = value
    return clean


def attention_passed(expected: Mapping[str, int], ratings: Mapping[str, int]) -> bool:
    """True when every expected item was answered with exactly its expected value."""
    return all(ratings.get(name) == value for name, value in expected.items())
