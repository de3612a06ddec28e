"""The compiled SVM kernel of the served pair equals scikit-learn (the estimators) to 1e-12."""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime

import numpy as np
import pytest
from numpy.typing import NDArray

from service.core.classifier import DominanceClassifier
from service.core.classifier.labels import to_level3
from service.core.classifier.scaling import scaled_extent
from service.modeling.compiled import compile_model
from service.modeling.serving import LoadedModel
from service.modeling.svm_kernel import SvmKernel
from tests.integration.ml_support import synthetic_training_set

TOL = {"rtol": 0, "atol": 1e-12}


def _inputs(features: NDArray[np.float64], seed: int) -> NDArray[np.float64]:
    """The training features, and points spanning and leaving their range."""
    rng = np.random.default_rng(seed)
    low, high = features.min(axis=0), features.max(axis=0)
    beyond = low + (high - low) * rng.uniform(-0.5, 1.5, size=(300, features.shape[1]))
    return np.vstack([features, beyond])


def _ovr_columns(decision: NDArray[np.float64]) -> NDArray[np.float64]:
    """scikit-learn's decision_function as one column per class (binary: (-d/2, d/2))."""
    if decision.ndim == 1:
        return np.column_stack([-decision / 2.0, decision / 2.0])
    return decision


@pytest.mark.parametrize("with_scores", [True, False])
def test_kernel_equals_the_estimators(with_scores: bool) -> None:
    features, y5 = synthetic_training_set(n=40, seed=11)
    r = np.linspace(-1, 1, y5.size) if with_scores else None
    model5 = DominanceClassifier().fit(features, y5, scores=r)
    model3 = DominanceClassifier().fit(features, to_level3(y5), scores=r)
    compiled = compile_model(model5, model3)
    assert compiled is not None and compiled.kernel is not None
    X = _inputs(features, seed=12)
    out = compiled.kernel.evaluate(X)
    np.testing.assert_array_equal(model5.classes_[out.level5], model5.predict(X))
    np.testing.assert_allclose(out.decision, model5.decision_function(X), **TOL)
    np.testing.assert_allclose(out.proba, model5.predict_proba(X), **TOL)
    np.testing.assert_allclose(out.score, model5.score_estimate(X), **TOL)
    np.testing.assert_array_equal(model3.classes_[out.level3], model3.predict(X))
    # The range-warning test: the same scaled values, bit for bit.
    np.testing.assert_array_equal(out.extent, scaled_extent(model5.scaler_, X).max(axis=1))
    # One gait at a time (the serving case) gives what the batch gives.
    for i in range(0, X.shape[0], 41):
        one = compiled.kernel.evaluate(X[i : i + 1])
        assert one.level5[0] == out.level5[i] and one.level3[0] == out.level3[i]
        np.testing.assert_array_equal(one.proba[0], out.proba[i])


def test_two_classes_and_no_three_level_model() -> None:
    features, y5 = synthetic_training_set(n=30, seed=13)
    y2 = np.where(np.isin(y5, ["HS", "S"]), "S", "D")
    model = DominanceClassifier().fit(features, y2)
    compiled = compile_model(model, None)
    assert compiled is not None and compiled.kernel is not None
    X = _inputs(features, seed=14)
    out = compiled.kernel.evaluate(X)
    np.testing.assert_array_equal(model.classes_[out.level5], model.predict(X))
    np.testing.assert_allclose(out.decision, _ovr_columns(model.decision_function(X)), **TOL)
    np.testing.assert_allclose(out.proba, model.predict_proba(X), **TOL)
    np.testing.assert_allclose(out.score, model.score_estimate(X), **TOL)
    assert (out.level3 == -1).all()


def test_pair_with_different_scalers_evaluates_each_with_its_own() -> None:
    features, y5 = synthetic_training_set(n=40, seed=15)
    model5 = DominanceClassifier().fit(features, y5)
    model3 = DominanceClassifier().fit(features[::-1] * 1.5, to_level3(y5)[::-1])
    kernel = SvmKernel.of(model5, model3, np.array([0.9, 0.65, -0.9, 0.0, -0.65]))
    X = _inputs(features, seed=16) * 1.1
    out = kernel.evaluate(X)
    np.testing.assert_array_equal(model5.classes_[out.level5], model5.predict(X))
    np.testing.assert_array_equal(model3.classes_[out.level3], model3.predict(X))


def test_served_answers_are_those_of_the_numpy_evaluation() -> None:
    features, y5 = synthetic_training_set(n=40, seed=17)
    model5 = DominanceClassifier().fit(features, y5, scores=np.linspace(-1, 1, y5.size))
    model3 = DominanceClassifier().fit(features, to_level3(y5))
    compiled = compile_model(model5, model3)
    assert compiled is not None and compiled.kernel is not None
    served = LoadedModel(1, datetime.now(UTC), 0.5, 0.5, "1", model5, model3, compiled)
    numpy_only = dataclasses.replace(served, compiled=dataclasses.replace(compiled, kernel=None))
    X = _inputs(features, seed=18)
    with_kernel = served.classify_features(X)
    without = numpy_only.classify_features(X)
    assert any(answer["warnings"] for answer in with_kernel)  # some gaits lie far outside
    for a, b in zip(with_kernel, without, strict=True):
        assert (a["level"], a["level3"], a["warnings"]) == (b["level"], b["level3"], b["warnings"])
        assert list(a["probabilities"]) == list(b["probabilities"])
        np.testing.assert_allclose(
            list(a["probabilities"].values()), list(b["probabilities"].values()), **TOL
        )
        assert a["score"] == pytest.approx(b["score"], rel=0, abs=1e-12)
