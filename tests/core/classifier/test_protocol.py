"""repeated_cv against a plain scikit-learn loop over the same splits, and its edge cases."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.model_selection import RepeatedStratifiedKFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import MinMaxScaler
from sklearn.svm import SVC

from service.core.classifier import LEVELS3, LEVELS5, plan_splits, repeated_cv, to_level3
from tests.core.classifier.conftest import make_level_table


def plain_pipeline() -> object:
    return make_pipeline(MinMaxScaler(feature_range=(-1, 1)), SVC(kernel="rbf"))


@pytest.mark.parametrize("scheme", [5, 3])
def test_fold_accuracies_equal_cross_val_score_exactly(level_table, scheme):
    X, y5 = level_table
    y = y5 if scheme == 5 else to_level3(y5)
    cv = RepeatedStratifiedKFold(n_splits=10, n_repeats=3, random_state=7)
    expected = cross_val_score(plain_pipeline(), X, y, cv=cv)

    result = repeated_cv(X, y, n_splits=10, n_repeats=3, random_state=7)

    np.testing.assert_array_equal(result.fold_accuracies.ravel(), expected)
    assert result.mean_accuracy == expected.mean()
    assert result.labels == (LEVELS5 if scheme == 5 else LEVELS3)


def test_out_of_fold_predictions_equal_a_pipeline_fitted_per_fold(level_table):
    X, y = level_table
    result = repeated_cv(X, y, n_repeats=2, random_state=3)
    cv = RepeatedStratifiedKFold(n_splits=10, n_repeats=2, random_state=3)
    expected = np.empty((2, len(y)), dtype=object)
    for i, (train, test) in enumerate(cv.split(X, y)):
        model = plain_pipeline().fit(X[train], y[train])  # type: ignore[attr-defined]
        expected[i // 10, test] = model.predict(X[test])
    got = np.asarray(result.labels, dtype=object)[result.oof_predictions]
    np.testing.assert_array_equal(got, expected)


def test_threads_give_identical_results(level_table):
    X, y = level_table
    one = repeated_cv(X, y, n_repeats=4, random_state=1)
    two = repeated_cv(X, y, n_repeats=4, random_state=1, n_jobs=2)
    np.testing.assert_array_equal(one.fold_accuracies, two.fold_accuracies)
    np.testing.assert_array_equal(one.oof_predictions, two.oof_predictions)


def test_confusion_matrix_counts_every_out_of_fold_prediction(level_table):
    X, y = level_table
    result = repeated_cv(X, y, n_repeats=3)
    assert result.confusion.shape == (5, 5)
    assert result.confusion.sum() == 3 * len(y)
    # Rows are true levels in HS..HD order: each row sums to that level's size times repeats.
    sizes = [int(np.sum(y == level)) for level in LEVELS5]
    np.testing.assert_array_equal(result.confusion.sum(axis=1), 3 * np.array(sizes))
    # The diagonal is the pooled number of correct answers.
    correct = sum(int(np.sum(np.asarray(LEVELS5)[row] == y)) for row in result.oof_predictions)
    assert np.trace(result.confusion) == correct
    normalised = result.confusion_normalised()
    np.testing.assert_allclose(normalised.sum(axis=1), 1.0)


def test_repeat_accuracy_and_sd_follow_their_definitions(level_table):
    X, y = level_table
    result = repeated_cv(X, y, n_repeats=5)
    np.testing.assert_allclose(result.repeat_accuracies, result.fold_accuracies.mean(axis=1))
    assert result.sd_accuracy == pytest.approx(np.std(result.repeat_accuracies, ddof=1))
    assert result.to_json()["n_repeats"] == 5
    assert "repeat_accuracies" not in result.to_json()
    assert len(result.to_json(include_repeats=True)["repeat_accuracies"]) == 5  # type: ignore[arg-type]


def test_progress_is_reported_after_each_repeat(level_table):
    X, y = level_table
    calls: list[tuple[int, int]] = []
    repeated_cv(X, y, n_repeats=3, progress=lambda done, total: calls.append((done, total)))
    assert calls == [(1, 3), (2, 3), (3, 3)]


def test_rare_class_keeps_ten_stratified_folds_with_a_note_and_matches_sklearn():
    X, y = make_level_table(sizes=(3, 12, 30, 12, 12), seed=4)
    result = repeated_cv(X, y, n_repeats=2, random_state=0)
    assert result.n_splits == 10 and result.stratified
    assert any("HS (3)" in note for note in result.notes)
    cv = RepeatedStratifiedKFold(n_splits=10, n_repeats=2, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        expected = cross_val_score(plain_pipeline(), X, y, cv=cv)
    np.testing.assert_array_equal(result.fold_accuracies.ravel(), expected)


def test_every_class_smaller_than_the_folds_reduces_the_folds():
    X, y = make_level_table(sizes=(2, 3, 4, 3, 2), seed=5)
    result = repeated_cv(X, y, n_repeats=2)
    assert result.n_splits == 4
    assert result.stratified
    assert any("using 4 stratified folds" in note for note in result.notes)


def test_fewer_gaits_than_folds_is_repeated_leave_one_out():
    X, y = make_level_table(sizes=(0, 2, 3, 2, 0), seed=6)
    plan = plan_splits(y, n_splits=10, n_repeats=2)
    assert plan.n_splits == 7 and not plan.stratified
    result = repeated_cv(X, y, n_repeats=2)
    assert result.fold_accuracies.shape == (2, 7)
    assert set(np.unique(result.fold_accuracies)) <= {0.0, 1.0}


def test_a_training_fold_with_one_class_predicts_it_and_says_so():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(4, 3))
    y = np.array(["N", "N", "N", "D"])
    result = repeated_cv(X, y, n_repeats=1)
    assert result.n_splits == 4
    # Leaving out the only D leaves a training fold of N alone; that D is predicted N.
    assert result.oof_predictions[0, 3] == LEVELS3.index("N")
    assert any("single class" in note for note in result.notes)


@pytest.mark.parametrize(
    ("X", "y", "message"),
    [
        (np.zeros((4, 2)), np.array(["N"] * 4), "at least two classes"),
        (np.zeros((1, 2)), np.array(["N"]), "at least 2"),
        (np.zeros((4, 2)), np.array(["N", "D", "N"]), "one label per row"),
        (np.array([[0.0, np.nan], [1.0, 2.0]]), np.array(["N", "D"]), "non-finite value"),
        (np.zeros(4), np.array(["N", "D", "N", "D"]), "expected (n_gaits, n_features)"),
    ],
)
def test_invalid_input_names_the_problem(X, y, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        repeated_cv(X, y, n_repeats=1)


@pytest.mark.parametrize("kwargs", [{"n_splits": 1}, {"n_repeats": 0}, {"n_jobs": 0}])
def test_invalid_protocol_parameters_are_refused(level_table, kwargs):
    X, y = level_table
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        repeated_cv(X, y, **({"n_repeats": 1} | kwargs))


def test_explicit_label_order_must_cover_the_labels(level_table):
    X, y = level_table
    with pytest.raises(ValueError, match="not in the label order"):
        repeated_cv(X, y, n_repeats=1, labels=LEVELS3)


def test_gram_engine_matches_cross_val_score_on_these_folds(level_table):
    # Verified equality (the gram engine rounds kernel values differently in the last bits).
    X, y = level_table
    cv = RepeatedStratifiedKFold(n_splits=10, n_repeats=3, random_state=2)
    expected = cross_val_score(plain_pipeline(), X, y, cv=cv)
    result = repeated_cv(X, y, n_repeats=3, random_state=2, engine="gram")
    np.testing.assert_array_equal(result.fold_accuracies.ravel(), expected)


def test_unknown_engine_is_refused(level_table):
    X, y = level_table
    with pytest.raises(ValueError, match="engine is 'fast'; expected one of"):
        repeated_cv(X, y, n_repeats=1, engine="fast")  # type: ignore[arg-type]


def test_constant_and_near_constant_features_scale_as_sklearn_does(level_table):
    # MinMaxScaler treats a range below ten machine epsilons as 1; the fold engine must too.
    X, y = level_table
    X = X.copy()
    X[:, 0] = 3.0
    X[:, 1] = 1.0 + (np.arange(len(y)) % 2) * 2e-16  # a range of one ulp
    cv = RepeatedStratifiedKFold(n_splits=10, n_repeats=2, random_state=8)
    expected = cross_val_score(plain_pipeline(), X, y, cv=cv)
    result = repeated_cv(X, y, n_repeats=2, random_state=8)
    np.testing.assert_array_equal(result.fold_accuracies.ravel(), expected)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    sizes=st.lists(st.integers(2, 14), min_size=2, max_size=5),
    n_features=st.integers(1, 8),
    n_splits=st.integers(2, 10),
)
def test_equality_with_sklearn_holds_for_random_tables(seed, sizes, n_features, n_splits):
    # Any class sizes (including ones smaller than the folds), any width, any fold count.
    rng = np.random.default_rng(seed)
    y = np.repeat(np.array(LEVELS5[: len(sizes)]), sizes)
    X = rng.normal(size=(len(y), n_features)) + (np.arange(len(y)) % 3)[:, None] * 0.5
    order = rng.permutation(len(y))
    X, y = X[order], y[order]
    plan = plan_splits(y, n_splits=n_splits, n_repeats=2, random_state=seed % 1000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        expected = cross_val_score(plain_pipeline(), X, y, cv=plan.splitter)
    result = repeated_cv(X, y, n_splits=n_splits, n_repeats=2, random_state=seed % 1000)
    np.testing.assert_array_equal(result.fold_accuracies.ravel(), expected)
