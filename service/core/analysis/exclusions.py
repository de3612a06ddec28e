"""Which answers the analysis uses: attention checks, implausibly fast answers, straight-lining.

An addition to the paper (which reports 703 responses "used" without saying how any were
screened); every rule is configurable and the counts of what each rule removed are reported.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.analysis.ratings import RatingsTable

__all__ = ["ExclusionReport", "ExclusionRules", "apply_exclusions"]


@dataclass(frozen=True)
class ExclusionRules:
    """Screening rules, applied in this order (a participant is counted under the first that hits).

    Parameters
    ----------
    exclude_failed_attention : bool, default True
        Drop every answer of a participant with any ``attention_passed`` false.
    min_watched_ms : float or None, default 1000.0
        An answer given after watching the clip for less than this many milliseconds is too fast
        to be a perception (four items cannot be read and answered in under a second).
        ``None`` disables the rule. Answers without ``watched_ms`` are never judged too fast.
    min_watched_fraction : float or None, default 1.0
        When clip durations are known (``clip_ms`` of ``apply_exclusions``), an answer given
        before ``min_watched_fraction`` of the clip played is too fast ("faster than the clip").
    max_fast_share : float, default 0.5
        A participant with more than this share of answers too fast is excluded entirely;
        below it, only the fast answers are dropped.
    exclude_straight_lining : bool, default True
        Drop a participant who gave one identical answer to every item of every trial: with two
        items of each polarity (dominant/confident against submissive/withdrawn), that
        contradicts itself on every trial.
    straight_lining_min_answers : int, default 8
        Judge straight-lining only with at least this many answers (two complete trials), so one
        genuinely neutral trial is not mistaken for it.
    """

    exclude_failed_attention: bool = True
    min_watched_ms: float | None = 1000.0
    min_watched_fraction: float | None = 1.0
    max_fast_share: float = 0.5
    exclude_straight_lining: bool = True
    straight_lining_min_answers: int = 8

    def __post_init__(self) -> None:
        if self.min_watched_ms is not None and not self.min_watched_ms >= 0:
            raise ValueError(f"min_watched_ms is {self.min_watched_ms}; expected >= 0 or None")
        if self.min_watched_fraction is not None and not self.min_watched_fraction >= 0:
            raise ValueError(
                f"min_watched_fraction is {self.min_watched_fraction}; expected >= 0 or None"
            )
        if not 0 <= self.max_fast_share <= 1:
            raise ValueError(f"max_fast_share is {self.max_fast_share}; expected 0..1")
        if self.straight_lining_min_answers < 2:
            raise ValueError(
                f"straight_lining_min_answers is {self.straight_lining_min_answers}; expected >= 2"
            )

    @classmethod
    def none(cls) -> ExclusionRules:
        """Rules that keep every rating (attention-check trials are still never analysed)."""
        return cls(
            exclude_failed_attention=False,
            min_watched_ms=None,
            min_watched_fraction=None,
            exclude_straight_lining=False,
        )


@dataclass(frozen=True)
class ExclusionReport:
    """What the screening removed, and why. The ``answers_*`` counts are item ratings (one row of
    the ratings table, four per trial), each counted once, under its first reason:
    attention-check trial, then excluded participant, then too fast."""

    rules: ExclusionRules
    participants_failed_attention: int
    participants_straight_lining: int
    participants_too_fast: int
    answers_attention_check: int
    answers_of_excluded_participants: int
    answers_too_fast: int

    @property
    def participants_excluded(self) -> int:
        return (
            self.participants_failed_attention
            + self.participants_straight_lining
            + self.participants_too_fast
        )

    @property
    def answers_excluded(self) -> int:
        return (
            self.answers_attention_check
            + self.answers_of_excluded_participants
            + self.answers_too_fast
        )

    def to_json(self) -> dict[str, Any]:
        """Counts per reason: ``participants``, and ``ratings`` in item ratings (four per
        trial); ``answers`` holds the same rating counts under their earlier name."""
        ratings = {
            "attention_check_trials": self.answers_attention_check,
            "of_excluded_participants": self.answers_of_excluded_participants,
            "too_fast": self.answers_too_fast,
            "total": self.answers_excluded,
        }
        return {
            "participants": {
                "failed_attention_check": self.participants_failed_attention,
                "straight_lining": self.participants_straight_lining,
                "too_fast": self.participants_too_fast,
                "total": self.participants_excluded,
            },
            "ratings": ratings,
            "answers": dict(ratings),
            "rules": asdict(self.rules),
        }


def _too_fast(
    table: RatingsTable, rules: ExclusionRules, clip_ms: Mapping[str, float] | None
) -> NDArray[np.bool_]:
    fast = np.zeros(table.n_answers, dtype=bool)
    watched = table.watched_ms
    if watched is None:
        return fast
    if rules.min_watched_ms is not None:
        fast |= watched < rules.min_watched_ms  # NaN (unknown) compares False: never too fast
    if rules.min_watched_fraction is not None and clip_ms:
        per_gait = np.array(
            [float(clip_ms.get(g, np.nan)) for g in table.gait_ids], dtype=np.float64
        )
        fast |= watched < rules.min_watched_fraction * per_gait[table.gait]
    return fast


def apply_exclusions(
    table: RatingsTable,
    rules: ExclusionRules | None = None,
    *,
    clip_ms: Mapping[str, float] | None = None,
) -> tuple[NDArray[np.bool_], ExclusionReport]:
    """Screen the answers of ``table``.

    Parameters
    ----------
    table : RatingsTable
    rules : ExclusionRules, optional
        Defaults to ``ExclusionRules()``.
    clip_ms : mapping of gait id to clip duration in milliseconds, optional
        Enables the "faster than the clip" rule (``rules.min_watched_fraction``).

    Returns
    -------
    keep : array of bool, shape (n_answers,)
        True for the answers the analysis uses (attention-check trials are always False).
    report : ExclusionReport
    """
    rules = ExclusionRules() if rules is None else rules
    n_participants = table.n_participants
    check = table.attention_check_mask()
    rated = ~check
    excluded = np.zeros(n_participants, dtype=bool)

    failed_attention = np.zeros(n_participants, dtype=bool)
    if rules.exclude_failed_attention and table.attention_passed is not None:
        failed = table.attention_passed == 0
        failed_attention = np.bincount(table.participant[failed], minlength=n_participants) > 0
    excluded |= failed_attention

    straight = np.zeros(n_participants, dtype=bool)
    if rules.exclude_straight_lining:
        who = table.participant[rated]
        values = table.rating[rated].astype(np.int64)
        count = np.bincount(who, minlength=n_participants)
        total = np.bincount(who, weights=values, minlength=n_participants)
        squares = np.bincount(who, weights=values * values, minlength=n_participants)
        # All answers equal exactly when the variance is zero: n * sum(x^2) == (sum x)^2, which
        # is exact in float64 for integer sums far beyond any study's size (< 2^53).
        same = count * squares == total * total
        straight = same & (count >= rules.straight_lining_min_answers) & ~excluded
    excluded |= straight

    fast = _too_fast(table, rules, clip_ms) & rated
    too_fast = np.zeros(n_participants, dtype=bool)
    if fast.any():
        who = table.participant[rated]
        count = np.bincount(who, minlength=n_participants)
        n_fast = np.bincount(table.participant[fast], minlength=n_participants)
        too_fast = (n_fast > rules.max_fast_share * count) & (count > 0) & ~excluded
    excluded |= too_fast

    of_excluded = excluded[table.participant] & rated
    keep = rated & ~of_excluded & ~fast
    report = ExclusionReport(
        rules=rules,
        participants_failed_attention=int(failed_attention.sum()),
        participants_straight_lining=int(straight.sum()),
        participants_too_fast=int(too_fast.sum()),
        answers_attention_check=int(check.sum()),
        answers_of_excluded_participants=int(of_excluded.sum()),
        answers_too_fast=int((fast & ~of_excluded).sum()),
    )
    return keep, report
