"""Nested cross-validation of C and gamma against GridSearchCV inside cross_val_score."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.model_selection import (
    GridSearchCV,
    RepeatedStratifiedKFold,
    StratifiedKFold,
    cross_val_score,
)
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import MinMaxScaler
from sklearn.svm import SVC

from service.core.classifier.tuning import nested_cv, select_svm

C_GRID = (0.5, 5.0)
GAMMA_GRID = ("scale", 0.05)


def grid_search(random_state: int) -> GridSearchCV:
    return GridSearchCV(
        make_pipeline(MinMaxScaler((-1, 1)), SVC(kernel="rbf")),
        {"svc__C": list(C_GRID), "svc__gamma": list(GAMMA_GRID)},
        cv=StratifiedKFold(n_splits=3, shuffle=True, random_state=random_state),
    )


def test_selection_equals_grid_search(level_table):
    X, y = level_table
    best, scores = select_svm(X, y, c_grid=C_GRID, gamma_grid=GAMMA_GRID, n_splits=3)
    search = grid_search(0).fit(X, y)
    np.testing.assert_array_equal(scores, search.cv_results_["mean_test_score"])
    assert best == (search.best_params_["svc__C"], search.best_params_["svc__gamma"])


def test_nested_cv_equals_cross_val_score_of_a_grid_search(level_table):
    X, y = level_table
    outer = RepeatedStratifiedKFold(n_splits=5, n_repeats=1, random_state=4)
    expected = cross_val_score(grid_search(4), X, y, cv=outer)
    result = nested_cv(
        X,
        y,
        c_grid=C_GRID,
        gamma_grid=GAMMA_GRID,
        n_splits=5,
        n_repeats=1,
        inner_splits=3,
        random_state=4,
    )
    np.testing.assert_array_equal(result.fold_accuracies.ravel(), expected)
    assert len(result.chosen) == 5
    assert sum(result.choice_counts().values()) == 5
    assert result.to_json()["n_splits"] == 5


def test_progress_and_small_classes(level_table):
    X, y = level_table
    seen: list[tuple[int, int]] = []
    nested_cv(
        X,
        y,
        c_grid=(1.0,),
        gamma_grid=("scale",),
        n_repeats=2,
        progress=lambda d, t: seen.append((d, t)),
    )
    assert seen == [(1, 2), (2, 2)]
    rng = np.random.default_rng(0)
    X_small = rng.normal(size=(12, 3))
    y_small = np.array(["N"] * 8 + ["D"] * 3 + ["S"])
    result = nested_cv(
        X_small, y_small, c_grid=(1.0,), gamma_grid=("scale",), n_repeats=1, n_splits=3
    )
    assert any("defaults C=1" in note for note in result.notes)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"c_grid": (0.0,)}, "C grid holds 0.0"),
        ({"gamma_grid": ("auto",)}, "gamma grid holds 'auto'"),
        ({"c_grid": ()}, "grids are empty"),
    ],
)
def test_bad_grids_are_named(level_table, kwargs, message):
    X, y = level_table
    with pytest.raises(ValueError, match=message):
        select_svm(X, y, **kwargs)
