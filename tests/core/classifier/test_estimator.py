"""DominanceClassifier against plain scikit-learn, and its probabilities and score estimate."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import expit
from sklearn.base import clone
from sklearn.model_selection import StratifiedKFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import MinMaxScaler
from sklearn.svm import SVC, SVR

from service.core.classifier import DominanceClassifier, DominanceRegressor, to_level3
from service.core.classifier.estimator import LEVEL_CENTRES5


def paper_pipeline():
    return make_pipeline(
        MinMaxScaler(feature_range=(-1, 1)), SVC(kernel="rbf", decision_function_shape="ovr")
    )


def test_predictions_and_decision_values_equal_the_paper_pipeline(level_table):
    X, y = level_table
    train, test = slice(0, 70), slice(70, None)
    ours = DominanceClassifier().fit(X[train], y[train])
    reference = paper_pipeline().fit(X[train], y[train])
    np.testing.assert_array_equal(ours.predict(X[test]), reference.predict(X[test]))
    np.testing.assert_array_equal(
        ours.decision_function(X[test]), reference.decision_function(X[test])
    )
    np.testing.assert_array_equal(ours.classes_, np.array(["D", "HD", "HS", "N", "S"]))


def test_scaler_is_fitted_on_the_training_data_only(level_table):
    X, y = level_table
    model = DominanceClassifier().fit(X[:70], y[:70])
    np.testing.assert_array_equal(model.scaler_.data_min_, X[:70].min(axis=0))
    np.testing.assert_array_equal(model.scaler_.data_max_, X[:70].max(axis=0))
    assert model.scaler_.feature_range == (-1, 1)


def test_probabilities_are_a_tempered_softmax_of_the_decision_values(level_table):
    X, y = level_table
    model = DominanceClassifier().fit(X, y)
    decision = model.decision_function(X[:10])
    shifted = decision / model.temperature_
    expected = np.exp(shifted - shifted.max(axis=1, keepdims=True))
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(model.predict_proba(X[:10]), expected, rtol=1e-12)
    np.testing.assert_array_equal(
        model.predict_proba(X).argmax(axis=1),
        model.decision_function(X).argmax(axis=1),
    )
    assert 0.1 <= model.temperature_ <= 100.0


def test_temperature_minimises_the_out_of_fold_log_loss(level_table):
    X, y = level_table
    model = DominanceClassifier(random_state=3).fit(X, y)
    # Rebuild the out-of-fold decision values independently with plain scikit-learn.
    folds = StratifiedKFold(n_splits=5, shuffle=True, random_state=3)
    oof = np.empty((len(y), 5))
    for train, test in folds.split(X, y):
        oof[test] = paper_pipeline().fit(X[train], y[train]).decision_function(X[test])
    truth = np.searchsorted(model.classes_, y)

    def log_loss(t: float) -> float:
        z = oof / t
        z = z - z.max(axis=1, keepdims=True)
        log_p = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
        return float(-log_p[np.arange(len(y)), truth].mean())

    best = log_loss(model.temperature_)
    assert best <= log_loss(model.temperature_ * 1.2) + 1e-9
    assert best <= log_loss(model.temperature_ / 1.2) + 1e-9


def test_binary_probability_is_a_logistic_of_the_signed_distance(level_table):
    X, y = level_table
    keep = np.isin(y, ["HS", "HD"])
    model = DominanceClassifier().fit(X[keep], y[keep])
    d = model.decision_function(X[keep])
    assert d.ndim == 1
    np.testing.assert_allclose(model.predict_proba(X[keep])[:, 1], expit(d / model.temperature_))


def test_tiny_classes_fall_back_to_temperature_one():
    X = np.array([[0.0, 0.0], [1.0, 1.0], [0.1, 0.0], [0.9, 1.0], [0.5, 0.4]])
    y = np.array(["S", "D", "S", "D", "N"])
    model = DominanceClassifier().fit(X, y)
    assert model.temperature_ == 1.0


def test_score_estimate_without_scores_weights_band_midpoints(level_table):
    X, y = level_table
    model = DominanceClassifier().fit(X, y)
    proba = model.predict_proba(X[:5])
    centres = np.array([LEVEL_CENTRES5[c] for c in model.classes_])
    np.testing.assert_allclose(model.score_estimate(X[:5]), proba @ centres)
    # Dominant gaits get higher estimates than submissive ones on these separated clusters.
    estimate = model.score_estimate(X)
    assert estimate[y == "HD"].mean() > estimate[y == "N"].mean() > estimate[y == "HS"].mean()


def test_score_estimate_three_levels_uses_their_midpoints(level_table):
    X, y = level_table
    model = DominanceClassifier().fit(X, to_level3(y))
    proba = model.predict_proba(X[:3])
    order = {"D": 0.75, "N": 0.0, "S": -0.75}
    np.testing.assert_allclose(
        model.score_estimate(X[:3]), proba @ np.array([order[c] for c in model.classes_])
    )


def test_score_estimate_with_scores_is_a_clipped_svr(level_table):
    X, y = level_table
    rng = np.random.default_rng(0)
    r = np.clip(rng.normal(size=len(y)), -1, 1)
    model = DominanceClassifier().fit(X, y, scores=r)
    reference = make_pipeline(MinMaxScaler((-1, 1)), SVR(kernel="rbf")).fit(X, r)
    np.testing.assert_array_equal(model.score_estimate(X), np.clip(reference.predict(X), -1.0, 1.0))


def test_regressor_clips_to_the_score_range():
    X = np.linspace(0, 1, 20).reshape(-1, 1)
    y = np.linspace(-3, 3, 20)
    predicted = DominanceRegressor(C=100.0).fit(X, y).predict(X)
    assert predicted.min() == -1.0 and predicted.max() == 1.0


def test_score_estimate_needs_levels_or_scores():
    X = np.array([[0.0], [1.0], [0.1], [0.9]])
    model = DominanceClassifier().fit(X, np.array([0, 1, 0, 1]))
    with pytest.raises(ValueError, match="needs dominance-level classes"):
        model.score_estimate(X)


@pytest.mark.parametrize(
    ("kwargs", "fit_kwargs", "message"),
    [
        ({"calibration_folds": 1}, {}, "calibration_folds is 1"),
        ({"calibration_folds": 2.5}, {}, "calibration_folds is 2.5"),
        ({}, {"scores": np.zeros(3)}, r"scores has shape \(3,\); expected \(92,\)"),
        ({}, {"scores": np.full(92, np.nan)}, "scores contains non-finite values"),
    ],
)
def test_bad_parameters_are_named(level_table, kwargs, fit_kwargs, message):
    X, y = level_table
    with pytest.raises(ValueError, match=message):
        DominanceClassifier(**kwargs).fit(X, y, **fit_kwargs)


def test_one_class_is_refused_with_the_class_named():
    with pytest.raises(ValueError, match=r"one class only \('N', 3 gaits\)"):
        DominanceClassifier().fit(np.zeros((3, 2)), np.array(["N", "N", "N"]))


def test_clone_keeps_parameters_and_drops_fitted_state(level_table):
    X, y = level_table
    model = DominanceClassifier(C=2.0, random_state=4).fit(X, y)
    copy = clone(model)
    assert copy.get_params() == {
        "C": 2.0,
        "gamma": "scale",
        "calibration_folds": 5,
        "random_state": 4,
    }
    assert not hasattr(copy, "svc_")
