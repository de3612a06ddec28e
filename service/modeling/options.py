"""What a training job is asked for (kept light: the CLI imports it without scikit-learn)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["DEFAULT_REPEATS", "TrainingOptions"]

DEFAULT_REPEATS = 2000


@dataclass(frozen=True)
class TrainingOptions:
    """What a training job was asked for; the defaults are the paper's protocol."""

    repeats: int = DEFAULT_REPEATS
    n_splits: int = 10
    seed: int = 0
    analysis_splits: int = 100
    weights: str = "pca"

    def __post_init__(self) -> None:
        for name in ("repeats", "n_splits", "analysis_splits"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} is {value!r}; expected a positive integer")
        if self.n_splits < 2:
            raise ValueError(f"n_splits is {self.n_splits}; expected at least 2")
        if self.weights not in ("pca", "paper"):
            raise ValueError(f"weights is {self.weights!r}; allowed: 'pca' or 'paper'")

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> TrainingOptions:
        known = {"repeats", "n_splits", "seed", "analysis_splits", "weights"}
        return cls(**{k: v for k, v in params.items() if k in known})

    def to_json(self) -> dict[str, Any]:
        return {
            "repeats": self.repeats,
            "n_splits": self.n_splits,
            "seed": self.seed,
            "analysis_splits": self.analysis_splits,
            "weights": self.weights,
        }
