"""The paper's evaluation protocol: 10-fold cross-validation repeated 2000 times (section 4)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.model_selection import RepeatedKFold, RepeatedStratifiedKFold
from threadpoolctl import threadpool_limits

from service.core.classifier.confusion import confusion_counts, confusion_to_json, row_normalised
from service.core.classifier.labels import level_order_for
from service.core.classifier.libsvm_folds import ENGINES, Engine, fit_predict_fold

__all__ = ["CVPlan", "CVResult", "ProgressCallback", "plan_splits", "repeated_cv"]

ProgressCallback = Callable[[int, int], None]
"""Called as ``progress(repeats_done, repeats_total)`` after each finished repeat."""


@dataclass(frozen=True)
class CVPlan:
    """How the folds are drawn: the scikit-learn splitter and why it was chosen."""

    splitter: RepeatedStratifiedKFold | RepeatedKFold
    n_splits: int
    n_repeats: int
    stratified: bool
    notes: tuple[str, ...]

    def folds(self, y: ArrayLike) -> list[tuple[NDArray[np.intp], NDArray[np.intp]]]:
        """All train/test index pairs, repeat by repeat (``n_repeats * n_splits`` of them).

        Pass the labels as the caller has them (strings, say): stratification orders classes
        by ``np.unique``, so recoded labels would give different folds than scikit-learn's.
        """
        y = np.asarray(y)
        placeholder = np.zeros((y.shape[0], 1))
        with warnings.catch_warnings():
            # The rare-class warning is replaced by a note in ``plan_splits``.
            warnings.filterwarnings(
                "ignore", message="The least populated class", category=UserWarning
            )
            return list(self.splitter.split(placeholder, y))


def plan_splits(
    y: ArrayLike, *, n_splits: int = 10, n_repeats: int = 2000, random_state: int = 0
) -> CVPlan:
    """Choose the splitter for ``y``, handling classes with fewer members than folds.

    Policy (an addition; the paper's classes were all large enough):

    - every class has at least ``n_splits`` members: ``RepeatedStratifiedKFold`` as asked;
    - some class has fewer members but the largest has at least ``n_splits``: still
      ``RepeatedStratifiedKFold`` with ``n_splits`` folds; scikit-learn places each member of a
      rare class in a different test fold, so that class is absent from some test folds (and a
      one-member class from one training fold per repeat). A note says which classes;
    - every class has fewer members than ``n_splits``: the folds are reduced to the size of the
      largest class (at least 2) and stay stratified, with a note;
    - fewer than ``n_splits`` gaits: non-stratified ``RepeatedKFold`` with one gait per fold
      (leave-one-out, repeated), with a note.

    Raises
    ------
    ValueError
        For fewer than 2 gaits, fewer than 2 classes, ``n_splits < 2`` or ``n_repeats < 1``.
    """
    labels = np.asarray(y)
    if labels.ndim != 1:
        raise ValueError(f"labels have shape {labels.shape}; expected one label per gait (1-D)")
    if isinstance(n_splits, bool) or not isinstance(n_splits, int) or n_splits < 2:
        raise ValueError(f"n_splits is {n_splits!r}; expected an integer of at least 2")
    if isinstance(n_repeats, bool) or not isinstance(n_repeats, int) or n_repeats < 1:
        raise ValueError(f"n_repeats is {n_repeats!r}; expected an integer of at least 1")
    n_samples = labels.shape[0]
    classes, counts = np.unique(labels, return_counts=True)
    if n_samples < 2:
        raise ValueError(f"{n_samples} labelled gait(s); cross-validation needs at least 2")
    if classes.size < 2:
        raise ValueError(
            f"every gait has the label {classes[0]!r}; a classifier needs at least two classes"
        )
    notes: list[str] = []
    if n_samples < n_splits:
        notes.append(
            f"only {n_samples} gaits for {n_splits} folds: using {n_samples} folds of one gait "
            "each (repeated leave-one-out), not stratified"
        )
        splitter: RepeatedStratifiedKFold | RepeatedKFold = RepeatedKFold(
            n_splits=n_samples, n_repeats=n_repeats, random_state=random_state
        )
        return CVPlan(splitter, n_samples, n_repeats, False, tuple(notes))
    used = n_splits
    if counts.max() < n_splits:
        used = max(2, int(counts.max()))
        notes.append(
            f"every class has fewer than {n_splits} members (largest: {int(counts.max())}); "
            f"using {used} stratified folds"
        )
    rare = [(str(c), int(k)) for c, k in zip(classes, counts, strict=True) if k < used]
    if rare:
        described = ", ".join(f"{c} ({k})" for c, k in rare)
        notes.append(
            f"classes with fewer members than the {used} folds: {described}; they are missing "
            "from some test folds, and a one-member class from one training fold per repeat"
        )
    splitter = RepeatedStratifiedKFold(
        n_splits=used, n_repeats=n_repeats, random_state=random_state
    )
    return CVPlan(splitter, used, n_repeats, True, tuple(notes))


@dataclass(frozen=True)
class CVResult:
    """The outcome of repeated k-fold cross-validation.

    Attributes
    ----------
    mean_accuracy : float
        Mean of all fold accuracies (equal to the mean of the repeat accuracies).
    sd_accuracy : float
        Standard deviation of the repeat accuracies (ddof=1; 0 for a single repeat).
    repeat_accuracies : ndarray, shape (n_repeats,)
        Per repeat, the mean of its fold accuracies (as ``cross_val_score(...).mean()``).
    fold_accuracies : ndarray, shape (n_repeats, n_splits)
        Share of each test fold predicted correctly, in ``splitter.split`` order.
    confusion : ndarray of int64, shape (n_labels, n_labels)
        Counts summed over all folds and repeats; rows true, columns predicted, in ``labels`` order.
    labels : tuple
        The label order (HS, S, N, D, HD or S, N, D for dominance levels).
    oof_predictions : ndarray of int16, shape (n_repeats, n_samples)
        Each gait's out-of-fold prediction per repeat, as an index into ``labels``.
    n_splits, n_repeats : int
        Folds and repeats actually used.
    stratified : bool
    notes : tuple of str
        Every deviation from the requested protocol, in words.
    """

    mean_accuracy: float
    sd_accuracy: float
    repeat_accuracies: NDArray[np.float64]
    fold_accuracies: NDArray[np.float64]
    confusion: NDArray[np.int64]
    labels: tuple[object, ...]
    oof_predictions: NDArray[np.int16] = field(repr=False)
    n_splits: int
    n_repeats: int
    stratified: bool
    notes: tuple[str, ...]

    def confusion_normalised(self) -> NDArray[np.float64]:
        """Rows of ``confusion`` divided by their sums (recall per level on the diagonal)."""
        return row_normalised(self.confusion)

    def to_json(self, *, include_repeats: bool = False) -> dict[str, object]:
        """A JSON-ready summary; ``include_repeats`` adds the per-repeat accuracies."""
        out: dict[str, object] = {
            "accuracy": self.mean_accuracy,
            "accuracy_sd": self.sd_accuracy,
            "n_splits": self.n_splits,
            "n_repeats": self.n_repeats,
            "stratified": self.stratified,
            "confusion": confusion_to_json(self.confusion, self.labels),
            "notes": list(self.notes),
        }
        if include_repeats:
            out["repeat_accuracies"] = self.repeat_accuracies.tolist()
        return out


@dataclass(frozen=True)
class _Encoded:
    features: NDArray[np.float64]
    targets: NDArray[np.generic]
    fit_codes: NDArray[np.intp]
    """Labels as indices into ``np.unique(targets)``: the class order SVC itself uses, which
    decides libsvm's one-versus-one pairs and its tie-breaks, so it must not be changed."""
    display_of_fit: NDArray[np.intp]
    """Maps a fit code to its index in ``order``."""
    order: tuple[object, ...]

    @property
    def display_codes(self) -> NDArray[np.intp]:
        return self.display_of_fit[self.fit_codes]


def _encode(X: ArrayLike, y: ArrayLike, labels: Sequence[object] | None) -> _Encoded:
    features = np.ascontiguousarray(np.asarray(X, dtype=np.float64))
    if features.ndim != 2:
        raise ValueError(f"X has shape {features.shape}; expected (n_gaits, n_features)")
    if not np.isfinite(features).all():
        row, col = np.argwhere(~np.isfinite(features))[0]
        raise ValueError(
            f"X contains a non-finite value ({features[row, col]!r}) at gait {row}, feature {col}; "
            "expected finite numbers"
        )
    targets = np.asarray(y)
    if targets.ndim != 1 or targets.shape[0] != features.shape[0]:
        raise ValueError(
            f"y has shape {targets.shape} but X has {features.shape[0]} rows; "
            "expected one label per row of X"
        )
    classes, fit_codes = np.unique(targets, return_inverse=True)
    order = tuple(labels) if labels is not None else level_order_for(classes.tolist())
    index = {label: i for i, label in enumerate(order)}
    unknown = sorted(str(c) for c in classes.tolist() if c not in index)
    if unknown:
        raise ValueError(f"labels {unknown} are not in the label order {list(order)}")
    display_of_fit = np.array([index[c] for c in classes.tolist()], dtype=np.intp)
    return _Encoded(features, targets, fit_codes.astype(np.intp), display_of_fit, order)


def repeated_cv(
    X: ArrayLike,
    y: ArrayLike,
    *,
    n_splits: int = 10,
    n_repeats: int = 2000,
    random_state: int = 0,
    progress: ProgressCallback | None = None,
    labels: Sequence[object] | None = None,
    C: float = 1.0,
    n_jobs: int = 1,
    engine: Engine = "exact",
) -> CVResult:
    """Repeated stratified k-fold accuracy of min-max + RBF SVC, scaled inside each fold.

    Parameters
    ----------
    X : array_like, shape (n_gaits, n_features)
        Feature vectors (the 29 of METHOD.md section 3), converted to float64 first (a plain
        pipeline given float32 would min-max scale in float32; the features are float64).
    y : array_like, shape (n_gaits,)
        Labels (for example the five or three dominance levels).
    n_splits, n_repeats : int
        10 and 2000 in the paper. See ``plan_splits`` for classes smaller than ``n_splits``.
    random_state : int
        Seed of ``RepeatedStratifiedKFold``; the same seed gives the same folds as scikit-learn.
    progress : callable, optional
        ``progress(repeats_done, n_repeats)``, called from the calling thread.
    labels : sequence, optional
        The label order of the confusion matrix; by default HS, S, N, D, HD or S, N, D when the
        labels are dominance levels, else sorted.
    C : float
        SVC's C (paper: the default 1.0).
    n_jobs : int
        Threads fitting folds in parallel (libsvm releases the GIL). 1 by default; results do
        not depend on it.
    engine : {"exact", "gram"}
        "exact" (default): per fold, the very libsvm calls SVC makes, so the predictions are
        bit-identical to scikit-learn's. "gram": a precomputed RBF kernel, about 1.5x faster;
        its predictions matched scikit-learn's on every fold measured, but that is verified,
        not guaranteed (see ``libsvm_folds``).

    Returns
    -------
    CVResult

    Notes
    -----
    Paper, section 4.2 and 6; METHOD.md section 4. Per fold, x' = 2 (x - min) / (max - min) - 1
    with min and max of the training fold, then ``SVC(kernel="rbf",
    decision_function_shape="ovr")`` with ``gamma = 1 / (n_features * Var(x'))``. Each fold is
    computed with the same libsvm calls ``SVC`` makes (see ``libsvm_folds``), so every fold's
    predictions equal those of ``cross_val_score(make_pipeline(MinMaxScaler((-1, 1)), SVC()),
    X, y, cv=RepeatedStratifiedKFold(n_splits, n_repeats, random_state))`` exactly, at a
    fraction of the time. Accuracy = share of test gaits whose predicted label equals the label.
    """
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs < 1:
        raise ValueError(f"n_jobs is {n_jobs!r}; expected a positive integer")
    if engine not in ENGINES:
        raise ValueError(f"engine is {engine!r}; expected one of {ENGINES}")
    data = _encode(X, y, labels)
    features, codes = data.features, data.fit_codes
    plan = plan_splits(
        data.targets, n_splits=n_splits, n_repeats=n_repeats, random_state=random_state
    )
    folds = plan.folds(data.targets)
    k = plan.n_splits

    def run_repeat(repeat: int) -> tuple[NDArray[np.float64], NDArray[np.intp], int]:
        accuracies = np.empty(k, dtype=np.float64)
        predictions = np.empty(codes.shape[0], dtype=np.intp)
        single = 0
        for f in range(k):
            train, test = folds[repeat * k + f]
            outcome = fit_predict_fold(
                features[train], codes[train], features[test], C=C, engine=engine
            )
            predictions[test] = outcome.predicted_codes
            accuracies[f] = np.mean(outcome.predicted_codes == codes[test])
            single += outcome.single_class
        return accuracies, predictions, single

    fold_acc = np.empty((plan.n_repeats, k), dtype=np.float64)
    oof = np.empty((plan.n_repeats, codes.shape[0]), dtype=np.int16)
    # Every matrix product here is tiny (at most n_gaits x n_gaits, for the gram engine): BLAS
    # threads only contend (measured 5-15x slower on a busy 2-core machine), so BLAS runs
    # single-threaded for the duration.
    with threadpool_limits(limits=1, user_api="blas"):
        if n_jobs == 1:
            outcomes = map(run_repeat, range(plan.n_repeats))
            single_class_folds = _collect(outcomes, fold_acc, oof, progress)
        else:
            with ThreadPoolExecutor(max_workers=n_jobs) as pool:
                single_class_folds = _collect(
                    pool.map(run_repeat, range(plan.n_repeats)), fold_acc, oof, progress
                )
    notes = list(plan.notes)
    if single_class_folds:
        notes.append(
            f"{single_class_folds} training fold(s) held a single class; their test gaits were "
            "all given that class"
        )
    repeat_acc = fold_acc.mean(axis=1)
    sd = float(repeat_acc.std(ddof=1)) if plan.n_repeats > 1 else 0.0
    n_labels = len(data.order)
    oof = data.display_of_fit[oof].astype(np.int16)
    confusion = confusion_counts(np.broadcast_to(data.display_codes, oof.shape), oof, n_labels)
    return CVResult(
        # The mean over all folds, summed exactly as np.mean(cross_val_score(...)) sums them.
        mean_accuracy=float(fold_acc.mean()),
        sd_accuracy=sd if math.isfinite(sd) else 0.0,
        repeat_accuracies=repeat_acc,
        fold_accuracies=fold_acc,
        confusion=confusion,
        labels=data.order,
        oof_predictions=oof,
        n_splits=k,
        n_repeats=plan.n_repeats,
        stratified=plan.stratified,
        notes=tuple(notes),
    )


def _collect(
    outcomes: Iterable[tuple[NDArray[np.float64], NDArray[np.intp], int]],
    fold_acc: NDArray[np.float64],
    oof: NDArray[np.int16],
    progress: ProgressCallback | None,
) -> int:
    single = 0
    total = fold_acc.shape[0]
    for repeat, (accuracies, predictions, n_single) in enumerate(outcomes):
        fold_acc[repeat] = accuracies
        oof[repeat] = predictions
        single += n_single
        if progress is not None:
            progress(repeat + 1, total)
    return single
