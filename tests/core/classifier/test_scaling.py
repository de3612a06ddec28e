"""Near-constant features, out-of-range inputs and the five- vs three-level answers."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.model_selection import RepeatedStratifiedKFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import MinMaxScaler
from sklearn.svm import SVC

from service.core.classifier import (
    DominanceClassifier,
    DominanceRegressor,
    fit_minmax,
    negligible_range,
    range_warnings,
    repeated_cv,
    to_level3,
)
from service.core.classifier.libsvm_folds import minmax_scale_pair
from tests.core.classifier.conftest import make_level_table

SHOULDER = 162.374197  # the demo walkers' former constant neck-shoulder angle (QA item 1)


def with_noisy_constant(X: np.ndarray, column: int = 1, seed: int = 0) -> np.ndarray:
    """A copy of X whose ``column`` is SHOULDER plus floating-point noise of ~1e-13."""
    rng = np.random.default_rng(seed)
    out = X.copy()
    out[:, column] = SHOULDER + rng.uniform(0.0, 1.7e-13, size=len(X))
    return out


@pytest.mark.parametrize(
    ("low", "high", "negligible"),
    [
        (160.0, 160.0 + 1.7e-13, True),  # noise on a large value
        (160.0, 160.0 + 1e-6, False),  # a real, if small, spread
        (0.0, 0.0, True),
        (0.0, 1e-10, True),  # |values| < 1: the absolute floor 1e-9 applies
        (0.0, 2e-9, False),
        (-5e9, -5e9 + 1.0, True),  # 1 is negligible against 5e9
        (-5e9, -5e9 + 10.0, False),
    ],
)
def test_negligible_range_is_relative_to_the_magnitude(
    low: float, high: float, negligible: bool
) -> None:
    assert negligible_range(np.array([low]), np.array([high])).tolist() == [negligible]


def test_fit_minmax_is_minmaxscaler_on_features_with_a_spread(level_table) -> None:
    X, _ = level_table
    ours, theirs = fit_minmax(X), MinMaxScaler(feature_range=(-1, 1)).fit(X)
    np.testing.assert_array_equal(ours.scale_, theirs.scale_)
    np.testing.assert_array_equal(ours.min_, theirs.min_)
    np.testing.assert_array_equal(ours.transform(X[:7] * 1.3), theirs.transform(X[:7] * 1.3))


def test_a_noisy_constant_is_scaled_as_minmaxscaler_scales_an_exact_constant(level_table) -> None:
    X, _ = level_table
    noisy = with_noisy_constant(X)
    exact = X.copy()
    exact[:, 1] = noisy[:, 1].min()
    ours, reference = fit_minmax(noisy), MinMaxScaler(feature_range=(-1, 1)).fit(exact)
    np.testing.assert_array_equal(ours.scale_, reference.scale_)
    np.testing.assert_array_equal(ours.min_, reference.min_)
    assert ours.scale_[1] == 2.0
    # Hand-derived: a real gait at 140 degrees is 2 (140 - min) - 1 = -45.75 after scaling,
    # not the ~1e14 that the plain scaler gives (scale 2 / 1.7e-13).
    probe = noisy[:1].copy()
    probe[0, 1] = 140.0
    assert ours.transform(probe)[0, 1] == pytest.approx(2.0 * (140.0 - SHOULDER) - 1.0)
    assert abs(MinMaxScaler(feature_range=(-1, 1)).fit(noisy).transform(probe)[0, 1]) > 1e13


def test_the_protocol_scaling_agrees_with_the_estimator_scaling(level_table) -> None:
    X, _ = level_table
    noisy = with_noisy_constant(with_noisy_constant(X, column=5, seed=1), column=17, seed=2)
    train, test = noisy[:60], noisy[60:]
    train_scaled, test_scaled = minmax_scale_pair(train, test)
    scaler = fit_minmax(train)
    np.testing.assert_array_equal(train_scaled, scaler.transform(train))
    np.testing.assert_array_equal(test_scaled, scaler.transform(test))


def test_repeated_cv_with_a_noisy_constant_equals_scikit_learn_on_the_exact_constant(
    level_table,
) -> None:
    X, y = level_table
    noisy = with_noisy_constant(X)
    exact = X.copy()
    exact[:, 1] = SHOULDER
    result = repeated_cv(noisy, y, n_repeats=2, random_state=4)
    cv = RepeatedStratifiedKFold(n_splits=10, n_repeats=2, random_state=4)
    expected = np.empty((2, len(y)), dtype=object)
    for i, (train, test) in enumerate(cv.split(exact, y)):
        pipeline = make_pipeline(MinMaxScaler(feature_range=(-1, 1)), SVC(kernel="rbf"))
        expected[i // 10, test] = pipeline.fit(exact[train], y[train]).predict(exact[test])
    got = np.asarray(result.labels, dtype=object)[result.oof_predictions]
    np.testing.assert_array_equal(got, expected)


def test_floating_noise_no_longer_erases_the_kernel(level_table) -> None:
    # QA item 1 in miniature: the training gaits share one angle up to 1e-13; new gaits differ
    # from it by a micro-degree. The plain pipeline scales that to ~1e7, every kernel value is
    # 0 and all gaits get the same decision values; the classifier ignores the noise.
    X, y = level_table
    noisy = with_noisy_constant(X)
    probes = noisy[:40] + np.random.default_rng(9).normal(0.0, 0.3, size=(40, X.shape[1]))
    probes[:, 1] = SHOULDER + 1e-6
    plain = make_pipeline(MinMaxScaler(feature_range=(-1, 1)), SVC(kernel="rbf"))
    plain_decisions = plain.fit(noisy, y).decision_function(probes)
    assert np.ptp(plain_decisions, axis=0).max() < 1e-9  # the bug: one answer for all

    model = DominanceClassifier().fit(noisy, y)
    at_constant = probes.copy()
    at_constant[:, 1] = SHOULDER
    np.testing.assert_allclose(
        model.decision_function(probes), model.decision_function(at_constant), atol=1e-9
    )
    assert np.ptp(model.predict_proba(probes), axis=0).max() > 0.3
    assert len(set(model.predict(probes).tolist())) >= 3
    regressor = DominanceRegressor().fit(noisy, np.linspace(-1, 1, len(y)))
    assert np.ptp(regressor.predict(probes)) > 0.1


def test_extrapolation_is_the_scaled_distance_from_the_middle() -> None:
    X = np.array([[0.0, 100.0], [10.0, 100.0 + 1e-12], [5.0, 100.0], [2.0, 100.0]])
    y = np.array(["S", "D", "D", "S"])
    model = DominanceClassifier().fit(X, y)
    probes = np.array([[5.0, 100.0], [25.0, 100.0], [-10.0, 101.0]])
    # Hand-derived: x' = 2 (x - 0) / 10 - 1; the near-constant column: x' = 2 (x - 100) - 1.
    np.testing.assert_allclose(
        model.extrapolation(probes), [[0.0, 1.0], [4.0, 1.0], [3.0, 1.0]], atol=1e-9
    )
    warnings = range_warnings(model, probes, ["speed_head", "angle_neck_shoulders"])
    assert warnings[0] == []
    assert warnings[1] == [
        "feature speed_head = 25 is outside the training range [0, 10] "
        "(scaled +4.00, where the range scales to [-1, 1])"
    ]
    # Farthest out first; a gait inside the range edge-to-edge gets no warning.
    assert [w.split(" ")[1] for w in warnings[2]] == ["speed_head"]
    assert len(range_warnings(model, probes, ["a", "b"], limit=1.0)[2]) == 1


@pytest.mark.parametrize("limit", [0.5, True, float("nan")])
def test_range_warnings_refuse_a_limit_inside_the_range(limit: float) -> None:
    model = DominanceClassifier().fit([[0.0], [1.0], [2.0], [3.0]], ["S", "D", "S", "D"])
    with pytest.raises(ValueError, match="limit"):
        range_warnings(model, [[1.0]], ["x"], limit=limit)


def test_range_warnings_need_one_name_per_feature() -> None:
    model = DominanceClassifier().fit([[0.0, 1], [1, 2], [2, 0], [3, 1]], ["S", "D", "S", "D"])
    with pytest.raises(ValueError, match="feature_names has 1 names"):
        range_warnings(model, [[1.0, 1.0]], ["x"])


def test_five_and_three_level_svms_are_separate_and_can_disagree() -> None:
    # Documented in DominanceClassifier: the served level3 is the three-level SVM's decision,
    # not a function of the five-level one, so the two answers can differ for the same gait.
    X, y5 = make_level_table(seed=1)
    five = DominanceClassifier().fit(X, y5)
    three = DominanceClassifier().fit(X, to_level3(y5))
    spread = np.random.default_rng(1).normal(0.0, 1.5, size=(300, X.shape[1]))
    probes = X.mean(axis=0) + spread * X.std(axis=0)
    merged_of_five = to_level3(five.predict(probes))
    assert (merged_of_five != three.predict(probes)).any()
