"""The dominance classifier (METHOD.md section 4) and its evaluation protocol."""

from service.core.classifier.estimator import DominanceClassifier, DominanceRegressor
from service.core.classifier.labels import LEVEL3_OF_LEVEL5, LEVELS3, LEVELS5, to_level3
from service.core.classifier.protocol import CVPlan, CVResult, plan_splits, repeated_cv

__all__ = [
    "LEVEL3_OF_LEVEL5",
    "LEVELS3",
    "LEVELS5",
    "CVPlan",
    "CVResult",
    "DominanceClassifier",
    "DominanceRegressor",
    "plan_splits",
    "repeated_cv",
    "to_level3",
]
