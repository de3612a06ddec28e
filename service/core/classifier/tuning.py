"""Nested cross-validation of C and gamma (an addition to the paper's defaults, METHOD.md s. 4).

The paper keeps SVC's defaults (C = 1, gamma = "scale"). METHOD.md allows tuning them "by nested
cross-validation, an addition": an inner cross-validation on each outer training fold picks
(C, gamma) from a grid, and the outer test fold scores that choice, so the reported accuracy is
not inflated by the selection. Folds are fitted with the same exact libsvm path as
``repeated_cv`` and equal scikit-learn's ``cross_val_score(GridSearchCV(...))`` fold for fold.
"""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.model_selection import StratifiedKFold

from service.core.classifier.libsvm_folds import fit_predict_fold
from service.core.classifier.protocol import ProgressCallback, plan_splits

__all__ = ["DEFAULT_C_GRID", "DEFAULT_GAMMA_GRID", "NestedCVResult", "nested_cv", "select_svm"]

DEFAULT_C_GRID: tuple[float, ...] = (0.1, 1.0, 10.0, 100.0)
DEFAULT_GAMMA_GRID: tuple[str | float, ...] = ("scale", 0.01, 0.1, 1.0)

Params = tuple[float, str | float]


@dataclass(frozen=True)
class NestedCVResult:
    """Outer-fold accuracies of the tuned classifier and which parameters each fold chose."""

    mean_accuracy: float
    sd_accuracy: float
    fold_accuracies: NDArray[np.float64]
    chosen: tuple[Params, ...]
    n_splits: int
    n_repeats: int
    notes: tuple[str, ...]

    def choice_counts(self) -> dict[str, int]:
        """How often each (C, gamma) was chosen, as ``"C=1, gamma=scale"`` -> count."""
        counts = Counter(f"C={c:g}, gamma={g}" for c, g in self.chosen)
        return dict(counts.most_common())

    def to_json(self) -> dict[str, object]:
        return {
            "accuracy": self.mean_accuracy,
            "accuracy_sd": self.sd_accuracy,
            "n_splits": self.n_splits,
            "n_repeats": self.n_repeats,
            "chosen": self.choice_counts(),
            "notes": list(self.notes),
        }


def _grid(c_grid: Sequence[float], gamma_grid: Sequence[str | float]) -> list[Params]:
    grid: list[Params] = []
    for c in c_grid:
        if isinstance(c, bool) or not isinstance(c, int | float) or not c > 0:
            raise ValueError(f"C grid holds {c!r}; expected positive numbers")
        for g in gamma_grid:
            if g != "scale" and (isinstance(g, bool) or not isinstance(g, int | float) or g <= 0):
                raise ValueError(f"gamma grid holds {g!r}; expected 'scale' or positive numbers")
            grid.append((float(c), g if g == "scale" else float(g)))
    if not grid:
        raise ValueError("the C and gamma grids are empty; expected at least one value each")
    return grid


def select_svm(
    X: ArrayLike,
    y: ArrayLike,
    *,
    c_grid: Sequence[float] = DEFAULT_C_GRID,
    gamma_grid: Sequence[str | float] = DEFAULT_GAMMA_GRID,
    n_splits: int = 5,
    random_state: int = 0,
) -> tuple[Params, NDArray[np.float64]]:
    """Pick (C, gamma) by stratified k-fold accuracy on (X, y).

    Returns
    -------
    best : (C, gamma)
        The grid entry with the highest mean fold accuracy; ties go to the earlier entry in
        C-major grid order (as ``GridSearchCV`` breaks them).
    scores : ndarray, shape (len(c_grid) * len(gamma_grid),)
        Mean fold accuracy of each entry, C-major.

    Notes
    -----
    The folds are ``StratifiedKFold(n_splits, shuffle=True, random_state)``, reduced to the
    smallest class size when a class is smaller (at least 2 members are needed per class).
    """
    features = np.ascontiguousarray(np.asarray(X, dtype=np.float64))
    labels = np.asarray(y)
    grid = _grid(c_grid, gamma_grid)
    classes, codes = np.unique(labels, return_inverse=True)
    smallest = int(np.bincount(codes).min())
    if classes.size < 2 or smallest < 2:
        raise ValueError(
            f"tuning needs at least two classes of at least 2 gaits; got {classes.size} "
            f"class(es), the smallest with {smallest}"
        )
    folds = list(
        StratifiedKFold(
            n_splits=min(n_splits, smallest), shuffle=True, random_state=random_state
        ).split(features, labels)
    )
    scores = np.empty(len(grid), dtype=np.float64)
    for i, (c, g) in enumerate(grid):
        accuracies = [
            np.mean(
                fit_predict_fold(
                    features[tr], codes[tr], features[te], C=c, gamma=g
                ).predicted_codes
                == codes[te]
            )
            for tr, te in folds
        ]
        scores[i] = np.mean(accuracies)
    return grid[int(np.argmax(scores))], scores


def nested_cv(
    X: ArrayLike,
    y: ArrayLike,
    *,
    c_grid: Sequence[float] = DEFAULT_C_GRID,
    gamma_grid: Sequence[str | float] = DEFAULT_GAMMA_GRID,
    n_splits: int = 10,
    n_repeats: int = 10,
    inner_splits: int = 5,
    random_state: int = 0,
    progress: ProgressCallback | None = None,
) -> NestedCVResult:
    """Repeated stratified k-fold accuracy of the classifier with (C, gamma) tuned per fold.

    Parameters
    ----------
    X, y
        As for ``repeated_cv``.
    c_grid, gamma_grid
        The candidates (defaults: C in 0.1, 1, 10, 100; gamma in "scale", 0.01, 0.1, 1).
    n_splits, n_repeats
        The outer protocol (``plan_splits`` handles small classes as in ``repeated_cv``). Each
        outer fold costs an inner cross-validation of every grid entry, so the default is 10
        repeats rather than the paper's 2000.
    inner_splits : int
        Folds of the inner selection (``select_svm``, seeded with ``random_state``).
    progress : callable, optional
        ``progress(repeats_done, n_repeats)``.

    Returns
    -------
    NestedCVResult
    """
    features = np.ascontiguousarray(np.asarray(X, dtype=np.float64))
    labels = np.asarray(y)
    if features.ndim != 2 or labels.shape != (features.shape[0],):
        raise ValueError(
            f"X has shape {features.shape} and y {labels.shape}; expected (n, n_features) and (n,)"
        )
    _grid(c_grid, gamma_grid)
    plan = plan_splits(labels, n_splits=n_splits, n_repeats=n_repeats, random_state=random_state)
    codes = np.unique(labels, return_inverse=True)[1]
    k = plan.n_splits
    accuracies = np.empty((plan.n_repeats, k), dtype=np.float64)
    chosen: list[Params] = []
    notes = list(plan.notes)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The least populated class", category=UserWarning)
        folds = list(plan.splitter.split(features, labels))
    for index, (train, test) in enumerate(folds):
        try:
            params, _ = select_svm(
                features[train],
                labels[train],
                c_grid=c_grid,
                gamma_grid=gamma_grid,
                n_splits=inner_splits,
                random_state=random_state,
            )
        except ValueError:
            params = (1.0, "scale")
            if "defaults" not in " ".join(notes):
                notes.append(
                    "some outer training folds had a class of fewer than 2 gaits; they used the "
                    "defaults C=1, gamma=scale"
                )
        chosen.append(params)
        outcome = fit_predict_fold(
            features[train], codes[train], features[test], C=params[0], gamma=params[1]
        )
        accuracies[index // k, index % k] = np.mean(outcome.predicted_codes == codes[test])
        if progress is not None and index % k == k - 1:
            progress(index // k + 1, plan.n_repeats)
    repeat = accuracies.mean(axis=1)
    return NestedCVResult(
        mean_accuracy=float(accuracies.mean()),
        sd_accuracy=float(repeat.std(ddof=1)) if plan.n_repeats > 1 else 0.0,
        fold_accuracies=accuracies,
        chosen=tuple(chosen),
        n_splits=k,
        n_repeats=plan.n_repeats,
        notes=tuple(notes),
    )
