"""The dominance classifier (METHOD.md section 4) and its evaluation protocol."""

from service.core.classifier.cross_dataset import (
    CrossDatasetRow,
    CrossDatasetTable,
    LevelScore,
    TableLayout,
    cross_dataset_table,
    paper_layout,
)
from service.core.classifier.estimator import DominanceClassifier, DominanceRegressor
from service.core.classifier.extrapolation import EXTRAPOLATION_LIMIT, range_warnings
from service.core.classifier.labels import LEVEL3_OF_LEVEL5, LEVELS3, LEVELS5, to_level3
from service.core.classifier.protocol import CVPlan, CVResult, plan_splits, repeated_cv
from service.core.classifier.scaling import NEGLIGIBLE_RANGE, fit_minmax, negligible_range
from service.core.classifier.serialization import (
    LoadedModel,
    ModelFormatError,
    ModelHeader,
    from_bytes,
    read_header,
    to_bytes,
)
from service.core.classifier.tuning import NestedCVResult, nested_cv, select_svm

__all__ = [
    "EXTRAPOLATION_LIMIT",
    "LEVEL3_OF_LEVEL5",
    "LEVELS3",
    "LEVELS5",
    "NEGLIGIBLE_RANGE",
    "CVPlan",
    "CVResult",
    "CrossDatasetRow",
    "CrossDatasetTable",
    "DominanceClassifier",
    "DominanceRegressor",
    "LevelScore",
    "LoadedModel",
    "ModelFormatError",
    "ModelHeader",
    "NestedCVResult",
    "TableLayout",
    "cross_dataset_table",
    "fit_minmax",
    "from_bytes",
    "negligible_range",
    "nested_cv",
    "paper_layout",
    "plan_splits",
    "range_warnings",
    "read_header",
    "repeated_cv",
    "select_svm",
    "to_bytes",
    "to_level3",
]
