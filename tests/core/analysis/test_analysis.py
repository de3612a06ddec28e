"""The whole analysis: INTERFACES.md's JSON, the paper's figures in shape, the edge cases."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from service.core.analysis import (
    ITEMS,
    AnalysisError,
    ExclusionRules,
    analyze,
    level3,
    level5,
    ratings_from_rows,
)
from tests.core.analysis.synthetic_ratings import latent_table


def trial(participant: str, gait: str, values: tuple[int, ...], dataset: str = "d") -> list[dict]:
    return [
        {"participant_id": participant, "gait_id": gait, "dataset": dataset, "item": item,
         "rating": value}
        for item, value in zip(ITEMS, values, strict=True)
    ]  # fmt: skip


def check_interface(obj: dict[str, Any]) -> None:
    """INTERFACES.md's analyze object: keys, nesting and types."""
    for key in ("n_gaits", "n_participants", "n_ratings"):
        assert type(obj[key]) is int
    split = obj["split_half"]
    for key in ("error_percent", "error_percent_sd", "single_split_error_percent"):
        assert isinstance(split[key], float)
    assert list(split["spearman_brown"]) == list(ITEMS)
    assert list(obj["correlations"]) == list(ITEMS)
    assert all(list(row) == list(ITEMS) for row in obj["correlations"].values())
    assert len(obj["pca"]["explained_variance_ratio"]) == 4
    assert list(obj["pca"]["loadings"]) == list(ITEMS)
    assert len(obj["gaits"]) == obj["n_gaits"]
    for gait in obj["gaits"]:
        assert set(gait) == {
            "gait_id", "dataset", "n_raters", "means", "score", "r", "level5", "level3"
        }  # fmt: skip
        assert isinstance(gait["gait_id"], str) and isinstance(gait["dataset"], str)
        assert type(gait["n_raters"]) is int
        assert list(gait["means"]) == list(ITEMS)
        assert -1.0 <= gait["r"] <= 1.0
        assert gait["level5"] == level5(gait["r"]) and gait["level3"] == level3(gait["r"])
    json.dumps(obj, allow_nan=False)  # valid JSON: no NaN anywhere


@pytest.fixture(scope="module")
def paper_like() -> tuple[Any, np.ndarray]:
    table, latent = latent_table(seed=0)
    return analyze(table, splits=100, seed=0), latent


def test_reproduces_the_paper_in_shape(paper_like: tuple[Any, np.ndarray]) -> None:
    result, latent = paper_like
    obj = result.to_json()
    check_interface(obj)
    assert obj["n_gaits"] == 179 and obj["n_participants"] == 703
    c = result.correlations
    off = ~np.eye(4, dtype=bool)
    assert ((np.abs(c[off]) > 0.8) & (np.abs(c[off]) < 0.95)).all()
    signs = np.sign(c)
    assert (signs[:2, :2] > 0).all() and (signs[2:, 2:] > 0).all()
    assert (signs[:2, 2:] < 0).all() and (signs[2:, :2] < 0).all()
    assert result.pca.explained_variance_ratio[0] > 0.85
    loadings = obj["pca"]["loadings"]
    assert loadings["dominant"] > 0 and loadings["confident"] > 0
    assert loadings["submissive"] < 0 and loadings["withdrawn"] < 0
    assert 2.0 < obj["split_half"]["error_percent"] < 12.0  # the paper: 7.09 %
    assert all(v > 0.8 for v in obj["split_half"]["spearman_brown"].values())
    # The score recovers the latent dominance it was generated from.
    r = np.empty(179)
    for gait in obj["gaits"]:  # ids are DATASET_INDEX, INDEX into the latent vector
        r[int(gait["gait_id"].split("_")[1])] = gait["r"]
    assert np.corrcoef(r, latent)[0, 1] > 0.95
    rs = [g["r"] for g in obj["gaits"]]
    assert min(rs) == -1.0 and max(rs) == 1.0
    assert set(obj["label_distribution"]) == {"BML", "CMU", "ICT"}
    assert sum(obj["label_distribution"]["BML"]["level5"].values()) == 119
    assert obj["warnings"] == [] and obj["exclusions"]["answers"]["total"] == 0


def test_deterministic_under_a_seed() -> None:
    table, _ = latent_table(n_participants=200, seed=1)
    a = analyze(table, splits=20, seed=4).to_json()
    b = analyze(table, splits=20, seed=4).to_json()
    c = analyze(table, splits=20, seed=5).to_json()
    assert a == b
    assert a["split_half"] != c["split_half"]
    assert a["gaits"] == c["gaits"]  # labels never depend on the splits


def test_row_order_does_not_change_the_result() -> None:
    rows = []
    rng = np.random.default_rng(0)
    for p in range(30):
        for g in rng.choice(8, size=4, replace=False):
            rows += trial(f"p{p}", f"g{g}", tuple(int(v) for v in rng.integers(1, 6, 4)))
    forward = analyze(ratings_from_rows(rows), splits=5).to_json()
    backward = analyze(ratings_from_rows(rows[::-1]), splits=5).to_json()
    assert forward == backward


def test_paper_weights_are_selectable(paper_like: tuple[Any, np.ndarray]) -> None:
    table, _ = latent_table(seed=0)
    paper = analyze(table, splits=2, weights="paper").to_json()
    assert paper["weights"] == {"mode": "paper", "submissive": -0.44, "withdrawn": -0.57,
                                "dominant": 0.43, "confident": 0.54}  # fmt: skip
    first = paper["gaits"][0]
    m = first["means"]
    expected = (
        0.43 * m["dominant"]
        + 0.54 * m["confident"]
        - 0.44 * m["submissive"]
        - 0.57 * m["withdrawn"]
    )
    assert first["score"] == pytest.approx(expected, abs=1e-12)
    pca = paper_like[0].to_json()
    assert pca["weights"]["mode"] == "pca"
    assert pca["weights"]["dominant"] == pca["pca"]["loadings"]["dominant"]


def test_means_and_raters_by_hand() -> None:
    rows = trial("a", "g1", (1, 2, 5, 4)) + trial("b", "g1", (2, 2, 4, 5))
    rows += trial("a", "g2", (5, 4, 1, 2)) + trial("c", "g3", (3, 3, 3, 3))
    rows += trial("c", "g1", (3, 2, 3, 3))
    obj = analyze(ratings_from_rows(rows), splits=3, rules=ExclusionRules.none()).to_json()
    g1 = next(g for g in obj["gaits"] if g["gait_id"] == "g1")
    # (1+2+3)/3, (2+2+2)/3, (5+4+3)/3, (4+5+3)/3
    assert g1["means"] == pytest.approx({"submissive": 2.0, "withdrawn": 2.0, "dominant": 4.0,
                                         "confident": 4.0})  # fmt: skip
    assert g1["n_raters"] == 3 and obj["n_ratings"] == 20 and obj["n_participants"] == 3


def test_a_gait_without_ratings_is_left_out_with_a_warning() -> None:
    rows = trial("a", "g1", (1, 2, 5, 4)) + trial("b", "g2", (4, 4, 2, 1))
    rows += trial("a", "g3", (3, 3, 3, 3)) + trial("b", "g3", (2, 3, 4, 3))
    rows = [r for r in rows if not (r["gait_id"] == "g2" and r["item"] == "confident")]
    obj = analyze(ratings_from_rows(rows), splits=3).to_json()
    assert [g["gait_id"] for g in obj["gaits"]] == ["g1", "g3"]
    assert obj["excluded_gaits"] == ["g2"]
    assert any("gait 'g2' (dataset 'd') has no ratings for confident" in w for w in obj["warnings"])


def test_excluded_raters_can_leave_a_gait_empty() -> None:
    rows = trial("a", "g1", (1, 2, 5, 4)) + trial("a", "g2", (4, 4, 2, 1))
    rows += trial("b", "g1", (2, 2, 4, 5)) + trial("b", "g2", (5, 4, 1, 1))
    rows += trial("liner", "g3", (3, 3, 3, 3)) + trial("liner", "g4", (3, 3, 3, 3))
    obj = analyze(ratings_from_rows(rows), splits=3).to_json()
    assert obj["n_gaits"] == 2 and obj["excluded_gaits"] == ["g3", "g4"]
    assert any("'g3' (dataset 'd') has no ratings left after the exclusions" in w
               for w in obj["warnings"])  # fmt: skip
    assert obj["exclusions"]["participants"]["straight_lining"] == 1


def test_attention_check_only_gaits_are_not_stimuli() -> None:
    rows = trial("a", "g1", (1, 2, 5, 4)) + trial("a", "g2", (4, 4, 2, 1))
    rows += trial("b", "g1", (2, 2, 4, 5)) + trial("b", "g2", (5, 4, 1, 1))
    check = [{**r, "is_attention_check": True, "attention_passed": True}
             for r in trial("a", "check", (1, 1, 1, 1))]  # fmt: skip
    rows = [{**r, "is_attention_check": False, "attention_passed": None} for r in rows] + check
    obj = analyze(ratings_from_rows(rows), splits=3).to_json()
    assert [g["gait_id"] for g in obj["gaits"]] == ["g1", "g2"]
    assert obj["excluded_gaits"] == [] and obj["n_ratings"] == 16
    assert obj["exclusions"]["answers"]["attention_check_trials"] == 4
    assert not any("check" in w for w in obj["warnings"])


def test_too_few_gaits_is_an_error() -> None:
    rows = trial("a", "g1", (1, 2, 5, 4)) + trial("b", "g1", (2, 2, 4, 5))
    with pytest.raises(AnalysisError, match="1 gait\\(s\\) have ratings for all four items"):
        analyze(ratings_from_rows(rows))
    with pytest.raises(AnalysisError, match="no ratings to analyse"):
        analyze(ratings_from_rows([]))


def test_identical_means_everywhere_is_an_error() -> None:
    rows = trial("a", "g1", (1, 2, 5, 4)) + trial("a", "g2", (1, 2, 5, 4))
    rows += trial("b", "g1", (2, 2, 4, 5)) + trial("b", "g2", (2, 2, 4, 5))
    with pytest.raises(AnalysisError, match="all 2 gaits have identical mean answers"):
        analyze(ratings_from_rows(rows))


def test_one_participant_has_no_split_half() -> None:
    rows = trial("solo", "g1", (1, 2, 5, 4)) + trial("solo", "g2", (4, 4, 2, 1))
    rows += trial("solo", "g3", (2, 3, 3, 3))
    obj = analyze(ratings_from_rows(rows)).to_json()
    assert obj["split_half"] is None
    assert any("at least 2 participants; got 1" in w for w in obj["warnings"])
    assert [g["level5"] for g in obj["gaits"]].count("HS") == 1


def test_a_dataset_with_one_gait_is_flagged() -> None:
    rows = trial("a", "g1", (1, 2, 5, 4), "BML") + trial("a", "g2", (4, 4, 2, 1), "BML")
    rows += trial("b", "x", (3, 3, 2, 3), "ICT") + trial("b", "g1", (2, 2, 4, 4), "BML")
    obj = analyze(ratings_from_rows(rows), splits=3).to_json()
    assert any("dataset 'ICT' has a single analysed gait" in w for w in obj["warnings"])
    assert sum(obj["label_distribution"]["ICT"]["level5"].values()) == 1


def test_equal_scores_give_neutral_levels_with_a_warning() -> None:
    # Means (4, 2, 4, 2) and (1, 3, 1, 3) differ by (-3, 1, -3, 1), which is orthogonal to the
    # paper's weights: -0.44*-3 - 0.57*1 + 0.43*-3 + 0.54*1 = 1.32 - 0.57 - 1.29 + 0.54 = 0.
    rows = trial("a", "g1", (4, 2, 4, 2)) + trial("a", "g2", (1, 3, 1, 3))
    rows += trial("b", "g1", (4, 2, 4, 2)) + trial("b", "g2", (1, 3, 1, 3))
    obj = analyze(ratings_from_rows(rows), splits=2, weights="paper").to_json()
    assert [g["r"] for g in obj["gaits"]] == [0.0, 0.0]
    assert [g["level5"] for g in obj["gaits"]] == ["N", "N"]
    assert any("same dominance score with the paper weights" in w for w in obj["warnings"])
    # The study's own first component separates them.
    pca = analyze(ratings_from_rows(rows), splits=2).to_json()
    assert sorted(g["r"] for g in pca["gaits"]) == [-1.0, 1.0]


def test_undefined_figures_are_null_not_nan() -> None:
    # withdrawn is 3 for every answer: its correlations are undefined.
    rows = trial("a", "g1", (1, 3, 5, 4)) + trial("a", "g2", (4, 3, 2, 1))
    rows += trial("b", "g1", (2, 3, 4, 5)) + trial("b", "g2", (5, 3, 1, 2))
    obj = analyze(ratings_from_rows(rows), splits=2).to_json()
    assert obj["correlations"]["withdrawn"]["dominant"] is None
    assert obj["correlations"]["dominant"]["confident"] is not None
    assert obj["split_half"]["spearman_brown"]["dominant"] is None  # two gaits only
    assert any("correlations are null" in w for w in obj["warnings"])
    json.dumps(obj, allow_nan=False)


def test_bad_arguments() -> None:
    table, _ = latent_table(n_participants=50, seed=2)
    with pytest.raises(ValueError, match="weights is 'mean'; expected one of pca, paper"):
        analyze(table, weights="mean")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="splits is 0"):
        analyze(table, splits=0)
    assert math.isnan(analyze(table, splits=1).split_half.error_percent_sd)  # type: ignore[union-attr]


def test_repeated_answers_are_counted_and_flagged() -> None:
    rows = trial("a", "g1", (1, 2, 5, 4)) + trial("a", "g2", (4, 4, 2, 1))
    rows += trial("b", "g1", (2, 2, 4, 5)) + trial("b", "g2", (5, 4, 1, 1))
    rows.append(dict(rows[0], rating=3))  # a answers submissive for g1 again: 1 then 3
    obj = analyze(ratings_from_rows(rows), splits=2).to_json()
    assert any(w.startswith("1 answer(s) repeat an item") for w in obj["warnings"])
    g1 = next(g for g in obj["gaits"] if g["gait_id"] == "g1")
    assert g1["means"]["submissive"] == pytest.approx((1 + 3 + 2) / 3)
    assert g1["n_raters"] == 2


def test_means_and_raters_match_a_plain_group_by() -> None:
    from collections import defaultdict

    table, _ = latent_table(n_participants=150, datasets={"A": (15, 5), "B": (9, 3)}, seed=9)
    result = analyze(table, splits=2, rules=ExclusionRules.none())
    answers: dict[tuple[str, str], list[int]] = defaultdict(list)
    raters: dict[str, set[str]] = defaultdict(set)
    for p, g, i, r in zip(table.participant, table.gait, table.item, table.rating, strict=True):
        answers[(table.gait_ids[g], ITEMS[i])].append(int(r))
        raters[table.gait_ids[g]].add(table.participant_ids[p])
    for gait in result.gaits:
        assert gait.n_raters == len(raters[gait.gait_id])
        for item in ITEMS:
            assert gait.means[item] == pytest.approx(np.mean(answers[(gait.gait_id, item)]))
    # the score is the first component's projection of the means
    w = result.pca.first
    for gait in result.gaits:
        expected = sum(w[k] * gait.means[item] for k, item in enumerate(ITEMS))
        assert gait.score == pytest.approx(expected, abs=1e-12)
