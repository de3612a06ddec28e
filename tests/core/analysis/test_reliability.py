"""Split-half reliability against hand arithmetic and a plain-Python reference."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest
from scipy import stats

from service.core.analysis import ITEMS, RatingsTable, spearman_brown, split_half
from service.core.analysis.reliability import half_errors, pearson
from tests.core.analysis.synthetic_ratings import latent_table

#            sub with dom conf
TWO_RATERS = {
    ("A", "g1"): (1, 2, 5, 4),
    ("A", "g2"): (3, 3, 3, 3),
    ("B", "g1"): (2, 2, 4, 5),
    ("B", "g2"): (5, 4, 1, 2),
}


def table_of(answers: dict[tuple[str, str], tuple[int, ...]]) -> RatingsTable:
    people = sorted({p for p, _ in answers})
    gaits = sorted({g for _, g in answers})
    rows = [
        (people.index(p), gaits.index(g), a, r)
        for (p, g), values in answers.items()
        for a, r in enumerate(values)
    ]
    p, g, a, r = (np.array(c) for c in zip(*rows, strict=True))
    return RatingsTable(
        participant=p, gait=g, item=a, rating=r,
        participant_ids=tuple(people), gait_ids=tuple(gaits), gait_datasets=("d",) * len(gaits),
    )  # fmt: skip


def run(table: RatingsTable, **kwargs: int) -> object:
    return split_half(
        table.participant, table.gait, table.item, table.rating, n_gaits=table.n_gaits, **kwargs
    )


def test_two_raters_by_hand() -> None:
    # Any split puts A in one half and B in the other, so m1 - m2 are A's minus B's answers:
    #   g1: |1-2|, |2-2|, |5-4|, |4-5| = 1, 0, 1, 1;   g2: |3-5|, |3-4|, |3-1|, |3-2| = 2, 1, 2, 1
    #   e = (1+2)/2, (0+1)/2, (1+2)/2, (1+1)/2 = 1.5, 0.5, 1.5, 1.0 points
    #   mean over the items 4.5/4 = 1.125 points = 100 * 1.125 / 4 = 28.125 % of the scale.
    result = run(table_of(TWO_RATERS), splits=5, seed=11)
    assert result.single_split_error_percent == pytest.approx(28.125, abs=1e-12)
    assert result.error_percent == pytest.approx(28.125, abs=1e-12)
    assert result.error_percent_sd == pytest.approx(0.0, abs=1e-12)
    assert result.error_percent_per_item.tolist() == pytest.approx([37.5, 12.5, 37.5, 25.0])
    # Two gaits are too few for a split-half correlation: undefined, not a fake 1.
    assert np.isnan(result.spearman_brown).all()


def test_half_errors_by_hand_for_one_named_split() -> None:
    # Three gaits, item "dominant" only (others unrated). Half 1 answers: g0 {4, 5}, g1 {2},
    # g2 {}; half 2: g0 {3}, g1 {1, 2}, g2 {5}.
    # m1 = 4.5, 2;  m2 = 3, 1.5 on the gaits rated in both halves (g0, g1):
    # e = (|4.5 - 3| + |2 - 1.5|) / 2 = (1.5 + 0.5) / 2 = 1.0 point.
    counts1 = np.zeros((3, 4))
    sums1 = np.zeros((3, 4))
    counts2 = np.zeros((3, 4))
    sums2 = np.zeros((3, 4))
    counts1[:, 2], sums1[:, 2] = [2, 1, 0], [9, 2, 0]
    counts2[:, 2], sums2[:, 2] = [1, 2, 1], [3, 3, 5]
    errors, correlations = half_errors(counts1, sums1, counts2, sums2)
    assert errors[2] == pytest.approx(1.0)
    assert np.isnan(errors[[0, 1, 3]]).all()
    assert np.isnan(correlations).all()  # two shared gaits: too few for a correlation


def test_spearman_brown_is_the_prophecy_formula() -> None:
    r = np.array([0.0, 0.5, 0.9, -0.5, 1.0])
    # 2r/(1+r): 0, 1/1.5, 1.8/1.9, -1/0.5, 2/2
    assert spearman_brown(r).tolist() == pytest.approx([0.0, 2 / 3, 1.8 / 1.9, -2.0, 1.0])
    assert np.isnan(spearman_brown([-1.0, np.nan])).all()


def test_pearson_matches_scipy() -> None:
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=30), rng.normal(size=30)
    assert pearson(x, y) == pytest.approx(stats.pearsonr(x, y).statistic, abs=1e-12)
    assert np.isnan(pearson(np.ones(5), y[:5]))


def reference_split_half(table: RatingsTable, splits: int, seed: int) -> tuple[list[float], list]:
    """The paper's procedure written out with dictionaries, from the same permutations."""
    rng = np.random.default_rng(seed)
    people = sorted(set(table.participant.tolist()))
    errors, corrected = [], []
    for _ in range(splits):
        order = rng.permutation(len(people))
        first = {people[i] for i in order[: len(people) // 2]}
        answers: dict[tuple[int, int, int], list[int]] = defaultdict(list)
        for p, g, a, r in zip(
            table.participant.tolist(), table.gait.tolist(), table.item.tolist(),
            table.rating.tolist(), strict=True,
        ):  # fmt: skip
            answers[(0 if p in first else 1, g, a)].append(r)
        per_item, sb = [], []
        for a in range(4):
            shared = sorted(
                g for g in range(table.n_gaits) if (0, g, a) in answers and (1, g, a) in answers
            )
            m1 = np.array([np.mean(answers[(0, g, a)]) for g in shared])
            m2 = np.array([np.mean(answers[(1, g, a)]) for g in shared])
            per_item.append(np.mean(np.abs(m1 - m2)) / 4 * 100)
            r = stats.pearsonr(m1, m2).statistic
            sb.append(2 * r / (1 + r))
        errors.append(float(np.mean(per_item)))
        corrected.append(sb)
    return errors, corrected


def test_matches_a_plain_reference_on_an_incomplete_design() -> None:
    table, _ = latent_table(n_participants=90, datasets={"A": (20, 6), "B": (10, 4)}, seed=2)
    result = run(table, splits=7, seed=3)
    errors, corrected = reference_split_half(table, splits=7, seed=3)
    assert result.per_split_error_percent.tolist() == pytest.approx(errors, abs=1e-10)
    assert result.single_split_error_percent == pytest.approx(errors[0], abs=1e-10)
    assert result.error_percent == pytest.approx(np.mean(errors), abs=1e-10)
    assert result.error_percent_sd == pytest.approx(np.std(errors, ddof=1), abs=1e-10)
    assert result.spearman_brown.tolist() == pytest.approx(np.mean(corrected, axis=0), abs=1e-10)


def test_seeded_and_sensitive_to_the_seed() -> None:
    table, _ = latent_table(n_participants=120, seed=4)
    a = run(table, splits=10, seed=1)
    b = run(table, splits=10, seed=1)
    c = run(table, splits=10, seed=2)
    assert a.per_split_error_percent.tolist() == b.per_split_error_percent.tolist()
    assert a.per_split_error_percent.tolist() != c.per_split_error_percent.tolist()


def test_more_raters_agree_better() -> None:
    few, _ = latent_table(n_participants=150, seed=6)
    many, _ = latent_table(n_participants=1500, seed=6)
    assert run(many, splits=10).error_percent < run(few, splits=10).error_percent
    assert (run(many, splits=10).spearman_brown > 0.9).all()


def test_needs_two_participants_and_one_split() -> None:
    one = table_of({("A", "g1"): (1, 2, 3, 4), ("A", "g2"): (2, 2, 2, 2)})
    with pytest.raises(ValueError, match="at least 2 participants; got 1"):
        run(one)
    with pytest.raises(ValueError, match="splits is 0; expected at least 1"):
        run(table_of(TWO_RATERS), splits=0)


def test_item_order_is_the_papers() -> None:
    assert ITEMS == ("submissive", "withdrawn", "dominant", "confident")
