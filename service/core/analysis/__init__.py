"""Perception analysis (METHOD.md section 2): reliability, correlations, PCA, scores, levels."""

from service.core.analysis.analysis import (
    WEIGHT_MODES,
    AnalysisError,
    AnalysisResult,
    GaitLabel,
    analyze,
)
from service.core.analysis.components import (
    PrincipalComponents,
    adjective_correlations,
    principal_components,
)
from service.core.analysis.exclusions import ExclusionReport, ExclusionRules, apply_exclusions
from service.core.analysis.items import ITEMS, LEVELS3, LEVELS5, PAPER_WEIGHTS
from service.core.analysis.means import GaitMeans, gait_means
from service.core.analysis.ratings import RatingsError, RatingsTable, ratings_from_rows
from service.core.analysis.reliability import SplitHalfResult, spearman_brown, split_half
from service.core.analysis.report import render_markdown
from service.core.analysis.responses_csv import read_responses_csv
from service.core.analysis.scores import (
    dominance_scores,
    level3,
    level5,
    levels3,
    levels5,
    normalise_scores,
)
from service.core.analysis.validation import (
    PairedComparison,
    ValidationGait,
    ValidationResult,
    participant_scores,
    validate_levels,
)

__all__ = [
    "ITEMS",
    "LEVELS3",
    "LEVELS5",
    "PAPER_WEIGHTS",
    "WEIGHT_MODES",
    "AnalysisError",
    "AnalysisResult",
    "ExclusionReport",
    "ExclusionRules",
    "GaitLabel",
    "GaitMeans",
    "PairedComparison",
    "PrincipalComponents",
    "RatingsError",
    "RatingsTable",
    "SplitHalfResult",
    "ValidationGait",
    "ValidationResult",
    "adjective_correlations",
    "analyze",
    "apply_exclusions",
    "dominance_scores",
    "gait_means",
    "level3",
    "level5",
    "levels3",
    "levels5",
    "normalise_scores",
    "participant_scores",
    "principal_components",
    "ratings_from_rows",
    "read_responses_csv",
    "render_markdown",
    "spearman_brown",
    "split_half",
    "validate_levels",
]
