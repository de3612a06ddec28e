"""Study design and balanced assignment: pure, seeded policy (no database, no web)."""

from service.core.study.assignment import (
    Allocation,
    DatasetState,
    PlannedTrial,
    allocate,
    apply_allocation,
    apply_release,
    choose_dataset,
    choose_gaits,
    dataset_load,
    is_abandoned,
    place_attention_checks,
)
from service.core.study.design import (
    DEFAULT_ANCHORS,
    DEFAULT_ITEMS,
    AttentionCheck,
    Item,
    attention_passed,
    default_attention_check,
    items_from_json,
    validate_ratings,
)

__all__ = [
    "DEFAULT_ANCHORS",
    "DEFAULT_ITEMS",
    "Allocation",
    "AttentionCheck",
    "DatasetState",
    "Item",
    "PlannedTrial",
    "allocate",
    "apply_allocation",
    "apply_release",
    "attention_passed",
    "choose_dataset",
    "choose_gaits",
    "dataset_load",
    "default_attention_check",
    "is_abandoned",
    "items_from_json",
    "place_attention_checks",
    "validate_ratings",
]
