"""The validation study's analysis (METHOD.md section 6; paper, section 5.5, Tables 6 and 7).

Participants rate characters made from gaits of known (predicted) dominance levels with the same
four items. Each answer set becomes a scalar with the paper's fixed weights, the per-gait means are
normalised to [-1, 1], and gaits of adjacent levels are compared by paired-samples t-tests over the
participants who rated both.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.analysis.exclusions import ExclusionRules, apply_exclusions
from service.core.analysis.items import ITEMS, LEVELS5, PAPER_WEIGHTS
from service.core.analysis.ratings import RatingsTable
from service.core.analysis.scores import normalise_scores, weight_vector

__all__ = [
    "PairedComparison",
    "ValidationGait",
    "ValidationResult",
    "participant_scores",
    "validate_levels",
]


def _number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class ValidationGait:
    """A gait of the validation study: its intended level, raters, mean score and normalised r."""

    gait_id: str
    level: str
    n_raters: int
    mean_score: float
    r: float


@dataclass(frozen=True)
class PairedComparison:
    """Paired-samples t-test of the scores of ``gait_a`` and ``gait_b`` (``t`` > 0 when ``gait_b``
    is rated more dominant) over the ``n`` participants who rated both."""

    gait_a: str
    gait_b: str
    level_a: str
    level_b: str
    n: int
    mean_difference: float
    t: float
    p: float

    def to_json(self) -> dict[str, Any]:
        return {
            "gait_a": self.gait_a,
            "gait_b": self.gait_b,
            "level_a": self.level_a,
            "level_b": self.level_b,
            "n": self.n,
            "mean_difference": _number(self.mean_difference),
            "t": _number(self.t),
            "p": _number(self.p),
        }


@dataclass(frozen=True)
class ValidationResult:
    gaits: tuple[ValidationGait, ...]
    comparisons: tuple[PairedComparison, ...]
    warnings: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "gaits": [
                {
                    "gait_id": g.gait_id,
                    "level": g.level,
                    "n_raters": g.n_raters,
                    "mean_score": g.mean_score,
                    "r": g.r,
                }
                for g in self.gaits
            ],
            "comparisons": [c.to_json() for c in self.comparisons],
            "warnings": list(self.warnings),
        }


def participant_scores(
    table: RatingsTable,
    keep: NDArray[np.bool_] | None = None,
    weights: Mapping[str, float] = PAPER_WEIGHTS,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Per (participant, gait) the score ``r_ij = w . answers`` of the four items.

    Parameters
    ----------
    table : RatingsTable
    keep : array of bool, optional
        The answers to use (e.g. from ``apply_exclusions``); all by default.
    weights : mapping of item to weight, default the paper's
        Paper, section 5.5: ``r_ij = 0.43 dom + 0.54 conf - 0.44 sub - 0.57 with``.

    Returns
    -------
    participant, gait, score : ndarray
        One entry per (participant, gait) pair that has an answer to every item; an item
        answered more than once by the same participant for the same gait enters as its mean.
    """
    w = weight_vector(weights)
    mask = np.ones(table.n_answers, dtype=bool) if keep is None else keep
    n_items = len(ITEMS)
    pair = table.participant[mask] * table.n_gaits + table.gait[mask]
    pairs, inverse = np.unique(pair, return_inverse=True)
    cell = inverse * n_items + table.item[mask]
    size = pairs.shape[0] * n_items
    counts = np.bincount(cell, minlength=size).reshape(-1, n_items)
    sums = np.bincount(cell, weights=table.rating[mask].astype(np.float64), minlength=size)
    sums = sums.reshape(-1, n_items)
    complete = (counts > 0).all(axis=1)
    means = sums[complete] / counts[complete]
    kept = pairs[complete]
    return kept // table.n_gaits, kept % table.n_gaits, means @ w


def _paired(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, float, float]:
    """Mean of b - a, and the paired t statistic and two-sided p (NaN when undefined)."""
    if a.shape[0] < 2:
        return (float(np.mean(b - a)) if a.shape[0] else float("nan")), math.nan, math.nan
    difference = b - a
    if float(np.ptp(difference)) == 0.0:  # zero variance: scipy would warn and divide by 0
        return float(difference[0]), math.nan, math.nan
    from scipy import stats  # here, not at import: scipy.stats costs ~50 MB and 0.3 s to load

    result = stats.ttest_rel(b, a)
    return float(difference.mean()), float(result.statistic), float(result.pvalue)


def validate_levels(
    table: RatingsTable,
    levels: Mapping[str, str],
    *,
    weights: Mapping[str, float] = PAPER_WEIGHTS,
    rules: ExclusionRules | None = None,
) -> ValidationResult:
    """Per-gait reported dominance and paired t-tests between gaits of adjacent levels.

    Parameters
    ----------
    table : RatingsTable
        The validation study's answers.
    levels : mapping of gait id to its intended level (HS, S, N, D or HD)
        Gaits of the table without a level are ignored, with a warning.
    weights : mapping, default the paper's fixed weights
    rules : ExclusionRules, optional
        Screening as in ``analyze`` (``ExclusionRules()`` by default).

    Returns
    -------
    ValidationResult
        Gaits in level order, then id; comparisons for every pair of gaits whose levels are
        adjacent (HS-S, S-N, N-D, D-HD), as in the paper's Table 7.

    Raises
    ------
    ValueError
        For a level that is not one of HS, S, N, D, HD, or fewer than two scored gaits.

    Notes
    -----
    Paper, section 5.5: ``r_ij = w . answers_ij``; ``r_i`` = mean over the participants who
    rated gait i, normalised to [-1, 1] over the gaits (``2 (r - min) / (max - min) - 1``);
    paired-samples t-tests (``scipy.stats.ttest_rel``) of ``r_ij`` between two gaits over the
    participants j who rated both.
    """
    unknown = sorted({level for level in levels.values() if level not in LEVELS5})
    if unknown:
        raise ValueError(f"levels {unknown} are not dominance levels; expected {LEVELS5}")
    warnings: list[str] = []
    keep, _ = apply_exclusions(table, rules)
    participant, gait, score = participant_scores(table, keep, weights)
    unlabelled = sorted({table.gait_ids[g] for g in np.unique(gait).tolist()} - set(levels))
    if unlabelled:
        warnings.append(f"gaits without an intended level are ignored: {', '.join(unlabelled)}")
    labelled = [
        g for g in range(table.n_gaits) if table.gait_ids[g] in levels and bool((gait == g).any())
    ]
    labelled.sort(key=lambda g: (LEVELS5.index(levels[table.gait_ids[g]]), table.gait_ids[g]))
    if len(labelled) < 2:
        raise ValueError(
            f"{len(labelled)} gait(s) with an intended level have complete answers; "
            "the validation needs at least 2"
        )
    by_gait = {g: (participant[gait == g], score[gait == g]) for g in labelled}
    means = np.array([by_gait[g][1].mean() for g in labelled])
    r, degenerate = normalise_scores(means)
    if degenerate:
        warnings.append("every gait has the same mean score; r is 0 for all of them")
    gaits = tuple(
        ValidationGait(
            gait_id=table.gait_ids[g],
            level=levels[table.gait_ids[g]],
            n_raters=int(by_gait[g][0].shape[0]),
            mean_score=float(means[k]),
            r=float(r[k]),
        )
        for k, g in enumerate(labelled)
    )
    comparisons: list[PairedComparison] = []
    for a in labelled:
        for b in labelled:
            level_a, level_b = levels[table.gait_ids[a]], levels[table.gait_ids[b]]
            if LEVELS5.index(level_b) - LEVELS5.index(level_a) != 1:
                continue
            people_a, scores_a = by_gait[a]
            people_b, scores_b = by_gait[b]
            shared, in_a, in_b = np.intersect1d(people_a, people_b, return_indices=True)
            difference, t, p = _paired(scores_a[in_a], scores_b[in_b])
            if shared.shape[0] < 2 or not math.isfinite(t):
                warnings.append(
                    f"the t-test of {table.gait_ids[a]} against {table.gait_ids[b]} is undefined "
                    f"({shared.shape[0]} participants rated both"
                    + (", with identical differences)" if shared.shape[0] >= 2 else ")")
                )
            comparisons.append(
                PairedComparison(
                    gait_a=table.gait_ids[a],
                    gait_b=table.gait_ids[b],
                    level_a=level_a,
                    level_b=level_b,
                    n=int(shared.shape[0]),
                    mean_difference=difference,
                    t=t,
                    p=p,
                )
            )
    return ValidationResult(gaits=gaits, comparisons=tuple(comparisons), warnings=tuple(warnings))
