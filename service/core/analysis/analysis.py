"""The whole perception analysis of METHOD.md section 2, from a ratings table to labelled gaits."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from service.core.analysis.components import (
    PrincipalComponents,
    adjective_correlations,
    principal_components,
)
from service.core.analysis.exclusions import ExclusionReport, ExclusionRules, apply_exclusions
from service.core.analysis.items import ITEMS, LEVELS3, LEVELS5, PAPER_WEIGHTS
from service.core.analysis.means import cell_totals, distinct_sorted, gait_means
from service.core.analysis.ratings import RatingsTable
from service.core.analysis.reliability import SplitHalfResult, split_half
from service.core.analysis.scores import (
    dominance_scores,
    levels3,
    levels5,
    normalise_scores,
    weight_vector,
)

__all__ = ["WEIGHT_MODES", "AnalysisError", "AnalysisResult", "GaitLabel", "analyze"]

WEIGHT_MODES = ("pca", "paper")
WeightMode = Literal["pca", "paper"]
# How many unrated gaits a warning names before it says "and N more".
_LISTED_GAITS = 10


class AnalysisError(ValueError):
    """The ratings do not support the analysis (no gaits left, no variance); says which and why."""


def _number(value: float) -> float | None:
    """JSON has no NaN: an undefined figure is null."""
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class GaitLabel:
    """One analysed gait: its means per item, dominance score, normalised r and levels."""

    gait_id: str
    dataset: str
    n_raters: int
    means: dict[str, float]
    score: float
    r: float
    level5: str
    level3: str

    def to_json(self) -> dict[str, Any]:
        return {
            "gait_id": self.gait_id,
            "dataset": self.dataset,
            "n_raters": self.n_raters,
            "means": dict(self.means),
            "score": self.score,
            "r": self.r,
            "level5": self.level5,
            "level3": self.level3,
        }


@dataclass(frozen=True, eq=False)
class AnalysisResult:
    """Everything ``analyze`` computed; ``to_json()`` is INTERFACES.md's analyze object."""

    n_gaits: int
    n_participants: int
    n_ratings: int
    split_half: SplitHalfResult | None
    correlations: NDArray[np.float64]
    pca: PrincipalComponents
    weights_mode: str
    weights: NDArray[np.float64]
    gaits: tuple[GaitLabel, ...]
    exclusions: ExclusionReport
    excluded_gaits: tuple[str, ...]
    warnings: tuple[str, ...]

    def label_distribution(self) -> dict[str, dict[str, dict[str, int]]]:
        """Per dataset (sorted), the number of gaits at each of the five and the three levels."""
        out: dict[str, dict[str, dict[str, int]]] = {}
        for dataset in sorted({g.dataset for g in self.gaits}):
            members = [g for g in self.gaits if g.dataset == dataset]
            five = Counter(g.level5 for g in members)
            three = Counter(g.level3 for g in members)
            out[dataset] = {
                "level5": {level: five.get(level, 0) for level in LEVELS5},
                "level3": {level: three.get(level, 0) for level in LEVELS3},
            }
        return out

    def split_half_json(self) -> dict[str, Any] | None:
        result = self.split_half
        if result is None:
            return None
        return {
            "error_percent": _number(result.error_percent),
            "error_percent_sd": _number(result.error_percent_sd),
            "single_split_error_percent": _number(result.single_split_error_percent),
            "spearman_brown": {
                name: _number(value)
                for name, value in zip(ITEMS, result.spearman_brown, strict=True)
            },
            "splits": result.n_splits,
            "seed": result.seed,
            "error_percent_per_item": {
                name: _number(value)
                for name, value in zip(ITEMS, result.error_percent_per_item, strict=True)
            },
            "half_correlation": {
                name: _number(value)
                for name, value in zip(ITEMS, result.half_correlation, strict=True)
            },
        }

    def to_json(self) -> dict[str, Any]:
        """INTERFACES.md's ``demeanor analyze --format json`` object, plus the extra keys
        ``weights``, ``label_distribution``, ``exclusions``, ``excluded_gaits`` and ``warnings``
        (and ``splits``, ``seed``, per-item errors inside ``split_half``)."""
        return {
            "n_gaits": self.n_gaits,
            "n_participants": self.n_participants,
            "n_ratings": self.n_ratings,
            "split_half": self.split_half_json(),
            "correlations": {
                a: {b: _number(self.correlations[i, j]) for j, b in enumerate(ITEMS)}
                for i, a in enumerate(ITEMS)
            },
            "pca": {
                "explained_variance_ratio": [float(v) for v in self.pca.explained_variance_ratio],
                "loadings": {name: float(v) for name, v in zip(ITEMS, self.pca.first, strict=True)},
            },
            "gaits": [g.to_json() for g in self.gaits],
            "weights": {
                "mode": self.weights_mode,
                **{name: float(w) for name, w in zip(ITEMS, self.weights, strict=True)},
            },
            "label_distribution": self.label_distribution(),
            "exclusions": self.exclusions.to_json(),
            "excluded_gaits": list(self.excluded_gaits),
            "warnings": list(self.warnings),
        }


def _usable_gaits(
    table: RatingsTable,
    counts: NDArray[np.float64],
    rated_at_all: NDArray[np.bool_],
    warnings: list[str],
) -> NDArray[np.bool_]:
    complete: NDArray[np.bool_] = np.asarray((counts > 0).all(axis=1))
    for g in np.flatnonzero(~complete).tolist():
        if not rated_at_all[g]:
            # Only ever shown as an attention check: not a stimulus of the analysis.
            continue
        missing = [name for name, c in zip(ITEMS, counts[g], strict=True) if c == 0]
        if len(missing) == len(ITEMS):
            reason = "has no ratings left after the exclusions"
        else:
            reason = f"has no ratings for {', '.join(missing)}"
        warnings.append(
            f"gait {table.gait_ids[g]!r} (dataset {table.gait_datasets[g]!r}) {reason}; "
            "it is left out of the analysis"
        )
    return complete


def _unrated_gaits(
    table: RatingsTable,
    rated_at_all: NDArray[np.bool_],
    expected_gaits: Mapping[str, str],
    warnings: list[str],
) -> list[str]:
    """The expected gaits without any rating (sorted), with one warning naming them."""
    rated = {table.gait_ids[g] for g in np.flatnonzero(rated_at_all).tolist()}
    unrated = sorted(set(expected_gaits) - rated)
    if unrated:
        per_dataset = Counter(str(expected_gaits[g]) for g in unrated)
        datasets = ", ".join(f"{name!r}: {n}" for name, n in sorted(per_dataset.items()))
        shown = ", ".join(repr(g) for g in unrated[:_LISTED_GAITS])
        more = f" and {len(unrated) - _LISTED_GAITS} more" if len(unrated) > _LISTED_GAITS else ""
        warnings.append(
            f"{len(unrated)} of the study's {len(expected_gaits)} gaits have no ratings at all "
            f"(per dataset {datasets}), so they are left out of the analysis: {shown}{more} "
            "(all listed in excluded_gaits)"
        )
    return unrated


def analyze(
    table: RatingsTable,
    *,
    splits: int = 100,
    seed: int = 0,
    weights: WeightMode = "pca",
    rules: ExclusionRules | None = None,
    clip_ms: Mapping[str, float] | None = None,
    expected_gaits: Mapping[str, str] | None = None,
) -> AnalysisResult:
    """The perception analysis: screening, split-half reliability, correlations, PCA, labels.

    Parameters
    ----------
    table : RatingsTable
    splits : int, default 100
        Random splits K for the split-half reliability (split 0 is the paper's one-split figure).
    seed : int, default 0
        Seeds the splits; the same table, splits and seed give the same result.
    weights : {"pca", "paper"}, default "pca"
        The score's weights: this study's first principal component, or the paper's published
        loadings (dominant 0.43, confident 0.54, submissive -0.44, withdrawn -0.57).
    rules : ExclusionRules, optional
        Screening rules; ``ExclusionRules()`` by default, ``ExclusionRules.none()`` to keep all.
    clip_ms : mapping of gait id to clip duration (ms), optional
        Enables the "answered faster than the clip" rule.
    expected_gaits : mapping of gait id to dataset, optional
        Every gait the study shows (``demeanor analyze --study`` passes the study's stimuli).
        Those without a single rating are not in ``table`` at all; with this mapping they are
        listed in ``excluded_gaits`` and named in a warning instead of vanishing silently.

    Returns
    -------
    AnalysisResult
        Gaits in sorted id order. Edge cases become warnings in ``result.warnings``: a gait with
        no (or incomplete) ratings is left out, a dataset with a single gait is flagged, fewer
        than two participants make the split-half null, equal scores give r = 0 (level N).

    Raises
    ------
    AnalysisError
        When fewer than two gaits have ratings for all four items, or all gaits have identical
        means (PCA and the normalisation are then undefined whatever the weights).
    ValueError
        For ``splits < 1`` or an unknown weights mode.

    Notes
    -----
    METHOD.md section 2; paper, sections 3.3-3.4. Per-gait means
    ``m[adj, i] = mean_j r[adj, i, j]``; PCA of the centred, unscaled N x 4 means with the first
    axis oriented so its dominant loading is positive; ``s_i = w . m_i``;
    ``r_i = 2 (s_i - min s) / (max s - min s) - 1``; five levels at -0.8, -0.5, 0.5 and 0.8.
    """
    if weights not in WEIGHT_MODES:
        raise ValueError(f"weights is {weights!r}; expected one of {', '.join(WEIGHT_MODES)}")
    if splits < 1:
        raise ValueError(f"splits is {splits}; expected at least 1")
    if table.n_answers == 0:
        raise AnalysisError("there are no ratings to analyse (the responses are empty)")
    warnings: list[str] = []
    keep, report = apply_exclusions(table, rules, clip_ms=clip_ms)

    rated_at_all = (
        np.bincount(table.gait[~table.attention_check_mask()], minlength=table.n_gaits) > 0
    )
    participant = table.participant[keep]
    gait = table.gait[keep]
    item = table.item[keep]
    rating = table.rating[keep]
    repeated = int(rating.shape[0]) - int(
        distinct_sorted((participant * table.n_gaits + gait) * len(ITEMS) + item).shape[0]
    )
    if repeated:
        warnings.append(
            f"{repeated} answer(s) repeat an item a participant already answered for the same "
            "gait; every answer counts in the means (check the input for duplicated rows)"
        )
    counts, _ = cell_totals(gait, item, rating, table.n_gaits)
    usable = _usable_gaits(table, counts, rated_at_all, warnings)
    n_usable = int(usable.sum())
    if n_usable < 2:
        raise AnalysisError(
            f"{n_usable} gait(s) have ratings for all four items after the exclusions "
            f"({report.answers_excluded} of {table.n_answers} item ratings excluded); "
            "the analysis needs at least 2"
        )
    excluded_gaits = tuple(
        table.gait_ids[g] for g in np.flatnonzero(~usable & rated_at_all).tolist()
    )
    if expected_gaits is not None:
        unrated = _unrated_gaits(table, rated_at_all, expected_gaits, warnings)
        excluded_gaits = tuple(sorted({*excluded_gaits, *unrated}))
    if not usable.all():
        in_usable = usable[gait]
        participant, gait, item, rating = (
            participant[in_usable],
            gait[in_usable],
            item[in_usable],
            rating[in_usable],
        )
    # Renumber the analysed gaits 0..N-1 (sorted id order is kept).
    gait_index = np.flatnonzero(usable)
    recode = np.full(table.n_gaits, -1, dtype=np.int64)
    recode[gait_index] = np.arange(n_usable)
    gait = recode[gait]
    stats = gait_means(participant, gait, item, rating, n_usable)
    gait_ids = [table.gait_ids[g] for g in gait_index.tolist()]
    datasets = [table.gait_datasets[g] for g in gait_index.tolist()]

    for dataset, size in sorted(Counter(datasets).items()):
        if size == 1:
            warnings.append(
                f"dataset {dataset!r} has a single analysed gait; its label distribution "
                "describes one gait only"
            )

    n_participants = int(np.count_nonzero(np.bincount(participant)))
    split: SplitHalfResult | None = None
    if n_participants < 2:
        warnings.append(
            f"split-half reliability needs at least 2 participants; got {n_participants}, "
            "so split_half is null"
        )
    else:
        split = split_half(
            participant, gait, item, rating, n_gaits=n_usable, splits=splits, seed=seed
        )
        if not math.isfinite(split.error_percent):
            warnings.append(
                "no gait was rated in both halves of any split; the split-half error is null"
            )
        elif not np.isfinite(split.spearman_brown).all():
            undefined = [
                n for n, v in zip(ITEMS, split.spearman_brown, strict=True) if not math.isfinite(v)
            ]
            warnings.append(
                "the Spearman-Brown coefficient is undefined (fewer than 3 gaits rated in both "
                f"halves, or a constant half) for {', '.join(undefined)}"
            )

    means = stats.means
    try:
        pca = principal_components(means)
    except ValueError as exc:
        raise AnalysisError(f"{exc}; dominance levels cannot be derived") from None
    correlations = adjective_correlations(means)
    if not np.isfinite(correlations).all():
        constant = [
            n for n, v in zip(ITEMS, np.diag(correlations), strict=True) if not math.isfinite(v)
        ]
        warnings.append(
            f"every gait has the same mean for {', '.join(constant)}; its correlations are null"
        )
    w = pca.first if weights == "pca" else weight_vector(PAPER_WEIGHTS)
    scores = dominance_scores(means, w)
    r, degenerate = normalise_scores(scores)
    if degenerate:
        warnings.append(
            f"all {n_usable} gaits have the same dominance score with the {weights} weights; "
            "the normalisation to [-1, 1] is undefined, so every r is 0 (level N)"
        )
    five = levels5(r)
    three = levels3(r)
    labels = tuple(
        GaitLabel(
            gait_id=gait_ids[i],
            dataset=datasets[i],
            n_raters=int(stats.n_raters[i]),
            means={name: float(v) for name, v in zip(ITEMS, means[i], strict=True)},
            score=float(scores[i]),
            r=float(r[i]),
            level5=five[i],
            level3=three[i],
        )
        for i in range(n_usable)
    )
    return AnalysisResult(
        n_gaits=n_usable,
        n_participants=n_participants,
        n_ratings=int(rating.shape[0]),
        split_half=split,
        correlations=correlations,
        pca=pca,
        weights_mode=weights,
        weights=w,
        gaits=labels,
        exclusions=report,
        excluded_gaits=excluded_gaits,
        warnings=tuple(warnings),
    )
