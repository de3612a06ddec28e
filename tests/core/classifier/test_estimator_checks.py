"""scikit-learn's own estimator contract checks on the classifier and the regressor."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sklearn.utils.estimator_checks import parametrize_with_checks

from service.core.classifier import DominanceClassifier, DominanceRegressor


@parametrize_with_checks([DominanceClassifier(), DominanceRegressor()])
def test_sklearn_contract(estimator: Any, check: Callable[[Any], None]) -> None:
    check(estimator)
