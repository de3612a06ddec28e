"""Properties of the analysis that hold for any input (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from service.core.analysis import ITEMS, LEVELS5, level5, normalise_scores, ratings_from_rows

scores = st.lists(
    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), min_size=2, max_size=40
)


@given(scores, st.floats(min_value=1e-3, max_value=1e3), st.floats(min_value=-1e3, max_value=1e3))
@settings(max_examples=100, deadline=None)
def test_normalisation_is_bounded_exact_at_the_ends_and_affine_invariant(
    values: list[float], scale: float, shift: float
) -> None:
    s = np.array(values)
    r, degenerate = normalise_scores(s)
    if degenerate:
        assert (r == 0).all()
        return
    assert r.min() == -1.0 and r.max() == 1.0
    assert r[np.argmin(s)] == -1.0 and r[np.argmax(s)] == 1.0
    moved, moved_degenerate = normalise_scores(s * scale + shift)
    if not moved_degenerate and np.ptp(s) > 1e-6 * max(1.0, np.abs(s).max()):
        assert np.allclose(moved, r, atol=1e-6)


@given(st.lists(st.floats(min_value=-1, max_value=1), min_size=2, max_size=50))
def test_levels_are_monotone_in_r(values: list[float]) -> None:
    ordered = sorted(values)
    ranks = [LEVELS5.index(level5(v)) for v in ordered]
    assert ranks == sorted(ranks)


answers = st.lists(
    st.tuples(
        st.sampled_from(["p1", "p2", "p3", "x,y", "=cmd"]),
        st.sampled_from(["g1", "g2", "g3"]),
        st.sampled_from(ITEMS),
        st.integers(1, 5),
    ),
    min_size=1,
    max_size=60,
)


@given(answers)
@settings(max_examples=50, deadline=None)
def test_rows_round_trip_into_the_table(rows: list[tuple[str, str, str, int]]) -> None:
    table = ratings_from_rows(
        {"participant_id": p, "gait_id": g, "dataset": f"d{g}", "item": i, "rating": r}
        for p, g, i, r in rows
    )
    back = sorted(
        (table.participant_ids[p], table.gait_ids[g], ITEMS[i], int(r))
        for p, g, i, r in zip(table.participant, table.gait, table.item, table.rating, strict=True)
    )
    assert back == sorted(rows)
    assert all(d == f"d{g}" for g, d in zip(table.gait_ids, table.gait_datasets, strict=True))
