"""The pair's SVMs share one kernel evaluation and still equal the estimators (sklearn)."""

from __future__ import annotations

import numpy as np

from service.core.classifier import DominanceClassifier
from service.core.classifier.labels import to_level3
from service.modeling.compiled import compile_model
from tests.integration.ml_support import synthetic_training_set


def test_pair_fitted_on_the_same_features_shares_one_kernel() -> None:
    features, y5 = synthetic_training_set(n=50, seed=8)
    r = np.linspace(-1, 1, y5.size)
    model5 = DominanceClassifier().fit(features, y5, scores=r)
    model3 = DominanceClassifier().fit(features, to_level3(y5), scores=r)
    compiled = compile_model(model5, model3)
    assert compiled is not None and compiled.shared is not None
    # five-level SVC, its SVR, three-level SVC
    sizes = np.diff(compiled.shared.cuts)
    assert sizes.tolist() == [
        model5.svc_.support_vectors_.shape[0],
        model5.regressor_.svr_.support_vectors_.shape[0],
        model3.svc_.support_vectors_.shape[0],
    ]
    rng = np.random.default_rng(9)
    low, high = features.min(axis=0), features.max(axis=0)
    X = np.vstack([features, low + (high - low) * rng.uniform(-0.2, 1.2, (300, low.size))])
    levels, proba, score, levels3 = compiled.evaluate(X)
    np.testing.assert_array_equal(levels, model5.predict(X))
    np.testing.assert_allclose(proba, model5.predict_proba(X), rtol=0, atol=1e-12)
    np.testing.assert_allclose(score, model5.score_estimate(X), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(levels3, model3.predict(X))
    # one row at a time (the serving case) gives the same answers as the batch
    for i in range(0, X.shape[0], 37):
        one = compiled.evaluate(X[i : i + 1])
        assert one[0][0] == levels[i] and one[3] is not None and one[3][0] == levels3[i]
        np.testing.assert_allclose(one[1][0], proba[i], rtol=0, atol=1e-12)


def test_pair_with_differently_scaled_features_evaluates_separately() -> None:
    features, y5 = synthetic_training_set(n=40, seed=10)
    model5 = DominanceClassifier().fit(features, y5)
    model3 = DominanceClassifier().fit(features[::-1] * 1.5, to_level3(y5)[::-1])
    compiled = compile_model(model5, model3)
    assert compiled is not None and compiled.shared is None
    X = features * 1.1
    levels, _, _, levels3 = compiled.evaluate(X)
    np.testing.assert_array_equal(levels, model5.predict(X))
    np.testing.assert_array_equal(levels3, model3.predict(X))
