"""The numpy evaluation of the fitted classifiers equals the estimators (reference: sklearn)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.core.classifier import DominanceClassifier
from service.core.classifier.labels import to_level3
from service.modeling.compiled import compile_model
from tests.integration.ml_support import synthetic_training_set


def _inputs(features: NDArray[np.float64], seed: int) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    low, high = features.min(axis=0), features.max(axis=0)
    return low + (high - low) * rng.uniform(-0.3, 1.3, size=(200, features.shape[1]))


@pytest.mark.parametrize("with_scores", [True, False])
def test_compiled_pair_equals_the_estimators(with_scores: bool) -> None:
    features, y5 = synthetic_training_set(n=40, seed=3)
    y3 = to_level3(y5)
    r = np.linspace(-1, 1, y5.size) if with_scores else None
    model5 = DominanceClassifier().fit(features, y5, scores=r)
    model3 = DominanceClassifier().fit(features, y3, scores=r)
    compiled = compile_model(model5, model3)
    assert compiled is not None
    X = np.vstack([features, _inputs(features, seed=4)])
    levels, proba, score, levels3 = compiled.evaluate(X)
    np.testing.assert_array_equal(levels, model5.predict(X))
    np.testing.assert_allclose(proba, model5.predict_proba(X), rtol=0, atol=1e-12)
    np.testing.assert_allclose(score, model5.score_estimate(X), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(levels3, model3.predict(X))


def test_two_class_models_compile_too() -> None:
    features, y5 = synthetic_training_set(n=30, seed=5)
    y2 = np.where(np.isin(y5, ["HS", "S"]), "S", "D")
    model = DominanceClassifier().fit(features, y2)
    compiled = compile_model(model, None)
    assert compiled is not None
    X = _inputs(features, seed=6)
    levels, proba, score, levels3 = compiled.evaluate(X)
    np.testing.assert_array_equal(levels, model.predict(X))
    np.testing.assert_allclose(proba, model.predict_proba(X), rtol=0, atol=1e-12)
    np.testing.assert_allclose(score, model.score_estimate(X), rtol=0, atol=1e-12)
    assert levels3 is None


def test_an_estimator_it_does_not_know_is_left_to_itself() -> None:
    class Unknown:
        pass

    assert compile_model(Unknown(), None) is None
