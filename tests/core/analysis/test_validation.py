"""The validation study's scores and paired t-tests (paper, section 5.5) against hand arithmetic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from service.core.analysis import ITEMS, ExclusionRules, ratings_from_rows, validate_levels

#                      sub with dom conf
ANSWERS = {
    ("p1", "HS1"): (5, 5, 1, 1),
    ("p2", "HS1"): (4, 5, 1, 2),
    ("p3", "HS1"): (5, 4, 2, 1),
    ("p1", "S1"): (4, 4, 2, 2),
    ("p2", "S1"): (3, 4, 2, 2),
    ("p3", "S1"): (4, 4, 1, 2),
    ("p1", "N1"): (2, 2, 4, 4),
    ("p2", "N1"): (3, 3, 3, 3),
}
LEVELS = {"HS1": "HS", "S1": "S", "N1": "N"}


def rows() -> list[dict[str, object]]:
    return [
        {"participant_id": p, "gait_id": g, "dataset": "validation", "item": item, "rating": v}
        for (p, g), values in ANSWERS.items()
        for item, v in zip(ITEMS, values, strict=True)
    ]


def test_scores_means_and_t_tests_by_hand() -> None:
    # r_ij = -0.44 sub - 0.57 with + 0.43 dom + 0.54 conf:
    #   HS1: p1 -2.20-2.85+0.43+0.54 = -4.08, p2 -1.76-2.85+0.43+1.08 = -3.10,
    #        p3 -2.20-2.28+0.86+0.54 = -3.08; mean -3.42
    #   S1:  p1 -1.76-2.28+0.86+1.08 = -2.10, p2 -1.32-2.28+0.86+1.08 = -1.66,
    #        p3 -1.76-2.28+0.43+1.08 = -2.53; mean -6.29/3 = -2.096667
    #   N1:  p1 -0.88-1.14+1.72+2.16 = 1.86, p2 3 * (-0.04) = -0.12; mean 0.87
    # r: HS1 -1, N1 1, S1 2 (-2.096667 + 3.42) / 4.29 - 1 = -0.383062
    result = validate_levels(ratings_from_rows(rows()), LEVELS, rules=ExclusionRules.none())
    by_id = {g.gait_id: g for g in result.gaits}
    assert [g.gait_id for g in result.gaits] == ["HS1", "S1", "N1"]
    assert by_id["HS1"].mean_score == pytest.approx(-3.42)
    assert by_id["S1"].mean_score == pytest.approx(-2.096667, abs=1e-6)
    assert by_id["N1"].mean_score == pytest.approx(0.87)
    assert [by_id[g].r for g in ("HS1", "S1", "N1")] == pytest.approx(
        [-1.0, -0.383062, 1.0], abs=1e-6
    )
    assert by_id["N1"].n_raters == 2
    # HS1 -> S1 over p1..p3: d = 1.98, 1.44, 0.55; mean 1.323333; sd
    # sqrt((0.656667^2 + 0.116667^2 + 0.773333^2) / 2) = 0.722103; t = 1.323333 / (0.722103 /
    # sqrt 3) = 3.1742 with 2 degrees of freedom.
    # S1 -> N1 over p1, p2: d = 3.96, 1.54; mean 2.75; sd 2.42 / sqrt 2 = 1.711198;
    # t = 2.75 / (1.711198 / sqrt 2) = 2.2727 with 1 degree of freedom.
    pairs = {(c.gait_a, c.gait_b): c for c in result.comparisons}
    assert set(pairs) == {("HS1", "S1"), ("S1", "N1")}  # HS-N is not adjacent
    first, second = pairs[("HS1", "S1")], pairs[("S1", "N1")]
    assert (first.n, second.n) == (3, 2)
    assert first.mean_difference == pytest.approx(1.323333, abs=1e-6)
    assert first.t == pytest.approx(3.1742, abs=1e-4)
    assert first.p == pytest.approx(2 * stats.t.sf(3.174222, df=2), abs=1e-5)
    assert second.t == pytest.approx(2.2727, abs=1e-4)
    assert second.p == pytest.approx(2 * stats.t.sf(2.272727, df=1), abs=1e-5)
    assert result.warnings == ()


def test_undefined_tests_and_unlabelled_gaits_are_reported() -> None:
    extra = [
        {"participant_id": "p9", "gait_id": "X", "dataset": "validation", "item": item,
         "rating": 3}
        for item in ITEMS
    ]  # fmt: skip
    only_two = [r for r in rows() if r["participant_id"] != "p3" and r["gait_id"] != "N1"]
    # p1 and p2 differ by 1.98 and 1.44 between HS1 and S1: defined; make them identical.
    result = validate_levels(
        ratings_from_rows(only_two + extra), {"HS1": "HS", "S1": "S"}, rules=ExclusionRules.none()
    )
    assert any("without an intended level are ignored: X" in w for w in result.warnings)
    assert result.comparisons[0].n == 2 and math.isfinite(result.comparisons[0].t)
    same = [dict(r) for r in only_two]
    for r in same:
        if r["participant_id"] == "p2":
            r["rating"] = dict(zip(ITEMS, ANSWERS[("p1", str(r["gait_id"]))], strict=True))[
                str(r["item"])
            ]
    result = validate_levels(ratings_from_rows(same), {"HS1": "HS", "S1": "S"},
                             rules=ExclusionRules.none())  # fmt: skip
    assert result.comparisons[0].t is not None and math.isnan(result.comparisons[0].t)
    assert any("identical differences" in w for w in result.warnings)
    assert result.to_json()["comparisons"][0]["t"] is None


def test_bad_levels_and_too_few_gaits() -> None:
    table = ratings_from_rows(rows())
    with pytest.raises(ValueError, match=r"levels \['X'\] are not dominance levels"):
        validate_levels(table, {"HS1": "X"})
    with pytest.raises(ValueError, match="1 gait\\(s\\) with an intended level"):
        validate_levels(table, {"HS1": "HS"}, rules=ExclusionRules.none())


def test_ordering_matches_the_papers_design() -> None:
    rng = np.random.default_rng(0)
    levels = {f"{lvl}{k}": lvl for lvl in ("HS", "S", "N", "D", "HD") for k in (1, 2)}
    truth = {"HS": -2.0, "S": -1.0, "N": 0.0, "D": 1.0, "HD": 2.0}
    data = []
    for p in range(40):
        for gait, level in levels.items():
            latent = truth[level] + rng.normal(scale=0.3)
            for item, sign in zip(ITEMS, (-1, -1, 1, 1), strict=True):
                value = int(np.clip(np.rint(3 + sign * latent + rng.normal(scale=0.5)), 1, 5))
                data.append({"participant_id": f"p{p}", "gait_id": gait, "dataset": "v",
                             "item": item, "rating": value})  # fmt: skip
    result = validate_levels(ratings_from_rows(data), levels)
    r = [g.r for g in result.gaits]
    assert r[0] <= r[1] < r[4] and r[-1] == 1.0 and min(r) == -1.0
    assert len(result.comparisons) == 4 * 4  # 2 x 2 pairs for each of 4 adjacent level pairs
    assert all(c.p < 0.05 and c.t > 0 for c in result.comparisons)
