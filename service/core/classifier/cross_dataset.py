"""The paper's cross-dataset accuracy table (METHOD.md section 4, the paper's Table 8).

Rows where the training and test gaits come from the same datasets are scored by repeated
cross-validation; rows that train on one group of datasets and test on another are scored by a
single fit and prediction. Every row is computed for both the five and the three levels.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.core.classifier.confusion import confusion_counts, confusion_to_json
from service.core.classifier.labels import LEVELS3, LEVELS5, to_level3
from service.core.classifier.libsvm_folds import fit_predict_fold
from service.core.classifier.protocol import CVResult, repeated_cv

__all__ = [
    "CrossDatasetRow",
    "CrossDatasetTable",
    "LevelScore",
    "TableLayout",
    "cross_dataset_table",
    "paper_layout",
]

Groups = tuple[str, ...]


@dataclass(frozen=True)
class TableLayout:
    """Which rows to compute: same-set groups (cross-validated) and train -> test transfers."""

    same_set: tuple[Groups, ...]
    transfers: tuple[tuple[Groups, Groups], ...]


def paper_layout(datasets: Sequence[str], *, base: str | None = None) -> TableLayout:
    """The paper's rows, generalised to any set of datasets.

    With ``base`` the largest dataset (ties broken by name) unless given, and the others ordered
    by size: "All" (every dataset, when there are several), then every combination containing
    ``base`` from largest to smallest (ending with ``base`` alone), then ``base`` -> each other
    dataset, then ``base`` -> all the others together when there are two or more. For BML (119),
    CMU (36), ICT (24) this is the paper's All, BML+CMU, BML+ICT, BML, BML->CMU, BML->ICT,
    BML->CMU+ICT.
    """
    sizes = Counter(datasets)
    if not sizes:
        raise ValueError("no datasets given; expected one dataset name per gait")
    ordered = sorted(sizes, key=lambda name: (-sizes[name], name))
    if base is None:
        base = ordered[0]
    elif base not in sizes:
        raise ValueError(f"base dataset {base!r} is not among the datasets {ordered}")
    others = [name for name in ordered if name != base]
    same: list[Groups] = []
    for k in range(len(others), -1, -1):
        for combo in combinations(others, k):
            same.append((base, *combo))
    transfers: list[tuple[Groups, Groups]] = [((base,), (other,)) for other in others]
    if len(others) > 1:
        transfers.append(((base,), tuple(others)))
    return TableLayout(same_set=tuple(same), transfers=tuple(transfers))


@dataclass(frozen=True)
class LevelScore:
    """One row's accuracy for one level scheme."""

    accuracy: float | None
    sd: float | None
    confusion: NDArray[np.int64]
    labels: tuple[str, ...]
    notes: tuple[str, ...]

    def to_json(self) -> dict[str, object]:
        return {
            "accuracy": self.accuracy,
            "accuracy_sd": self.sd,
            "confusion": confusion_to_json(self.confusion, self.labels),
            "notes": list(self.notes),
        }


@dataclass(frozen=True)
class CrossDatasetRow:
    """A row of the table: its name (e.g. "BML+CMU", "BML->ICT") and its scores."""

    name: str
    kind: Literal["cv", "transfer"]
    train: Groups
    test: Groups
    n_train: int
    n_test: int
    levels5: LevelScore
    levels3: LevelScore

    def to_json(self) -> dict[str, object]:
        return {
            "name": self.name,
            "kind": self.kind,
            "train": list(self.train),
            "test": list(self.test),
            "n_train": self.n_train,
            "n_test": self.n_test,
            "accuracy5": self.levels5.accuracy,
            "accuracy3": self.levels3.accuracy,
            "levels5": self.levels5.to_json(),
            "levels3": self.levels3.to_json(),
        }


@dataclass(frozen=True)
class CrossDatasetTable:
    """All rows, in layout order, and the protocol they were computed with."""

    rows: tuple[CrossDatasetRow, ...]
    n_splits: int
    n_repeats: int
    random_state: int

    def row(self, name: str) -> CrossDatasetRow:
        """The row called ``name``; KeyError naming the available rows otherwise."""
        for row in self.rows:
            if row.name == name:
                return row
        raise KeyError(f"no row {name!r}; the rows are {[r.name for r in self.rows]}")

    def to_json(self) -> dict[str, object]:
        return {
            "n_splits": self.n_splits,
            "n_repeats": self.n_repeats,
            "random_state": self.random_state,
            "rows": [row.to_json() for row in self.rows],
        }

    def to_markdown(self) -> str:
        """The table in the paper's form: rows, then 3-level and 5-level accuracy in percent."""

        def percent(value: float | None) -> str:
            return "n/a" if value is None else f"{100 * value:.2f}"

        lines = ["| train / test | gaits | 3 levels (%) | 5 levels (%) |", "|---|---|---|---|"]
        for row in self.rows:
            size = str(row.n_train) if row.kind == "cv" else f"{row.n_train} -> {row.n_test}"
            lines.append(
                f"| {row.name} | {size} | {percent(row.levels3.accuracy)} | "
                f"{percent(row.levels5.accuracy)} |"
            )
        return "\n".join(lines)


def _cv_score(result: CVResult) -> LevelScore:
    return LevelScore(
        accuracy=result.mean_accuracy,
        sd=result.sd_accuracy,
        confusion=result.confusion,
        labels=tuple(str(label) for label in result.labels),
        notes=result.notes,
    )


def _unscored(labels: tuple[str, ...], note: str) -> LevelScore:
    n = len(labels)
    return LevelScore(None, None, np.zeros((n, n), dtype=np.int64), labels, (note,))


def _transfer_score(
    X: NDArray[np.float64],
    y: NDArray[np.str_],
    train: NDArray[np.bool_],
    test: NDArray[np.bool_],
    labels: tuple[str, ...],
) -> LevelScore:
    # Train codes follow np.unique over the training labels, the order SVC itself would use.
    classes, codes = np.unique(y[train], return_inverse=True)
    notes: list[str] = []
    outcome = fit_predict_fold(X[train], codes.astype(np.intp), X[test])
    if outcome.single_class:
        notes.append(f"the training gaits all have the label {classes[0]}; it was predicted")
    predicted = classes[outcome.predicted_codes]
    index = {label: i for i, label in enumerate(labels)}
    confusion = confusion_counts(
        [index[v] for v in y[test].tolist()], [index[v] for v in predicted.tolist()], len(labels)
    )
    missing = sorted(set(y[test].tolist()) - set(classes.tolist()), key=labels.index)
    if missing:
        notes.append(f"levels {missing} occur only in the test gaits and cannot be predicted")
    return LevelScore(float(np.mean(predicted == y[test])), None, confusion, labels, tuple(notes))


class _Ticker:
    """Progress over the whole table, in units of repeats and transfer fits."""

    def __init__(self, total: int, callback: Callable[[int, int], None] | None) -> None:
        self.total = total
        self.done = 0
        self.callback = callback

    def reach(self, done: int) -> None:
        self.done = done
        if self.callback is not None:
            self.callback(done, self.total)


def cross_dataset_table(
    X: ArrayLike,
    levels5: ArrayLike,
    datasets: Sequence[str],
    *,
    layout: TableLayout | None = None,
    base: str | None = None,
    n_splits: int = 10,
    n_repeats: int = 2000,
    random_state: int = 0,
    n_jobs: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> CrossDatasetTable:
    """Accuracy per group of datasets, for five and three levels (the paper's Table 8).

    Parameters
    ----------
    X : array_like, shape (n_gaits, n_features)
    levels5 : array_like of str, shape (n_gaits,)
        Five-level labels HS, S, N, D, HD; the three levels are derived (HS, S -> S; D, HD -> D).
    datasets : sequence of str, one per gait
    layout : TableLayout, optional
        The rows to compute; by default ``paper_layout(datasets, base=base)``.
    n_splits, n_repeats, random_state, n_jobs
        The protocol of ``repeated_cv`` for the same-set rows (paper: 10 and 2000).
    progress : callable, optional
        ``progress(units_done, units_total)`` where a unit is one cross-validation repeat or
        one transfer fit, over the whole table.

    Returns
    -------
    CrossDatasetTable

    Notes
    -----
    Paper, section 6 and Table 8; METHOD.md section 4: "where train and test sets are the same,
    10-fold cross-validation repeated 2000 times; otherwise train on one dataset group and test
    on another". A row whose gaits carry a single level cannot be scored; it stays in the table
    with accuracy None and a note, rather than failing the whole table.
    """
    features = np.ascontiguousarray(np.asarray(X, dtype=np.float64))
    y5 = np.asarray(levels5).astype(str)
    names = np.asarray(list(datasets), dtype=object)
    if features.ndim != 2 or not (features.shape[0] == y5.shape[0] == names.shape[0]):
        raise ValueError(
            f"X has shape {features.shape}, levels5 {y5.shape} and datasets {names.shape}; "
            "expected one row, one label and one dataset per gait"
        )
    y3 = to_level3(y5)
    plan = layout if layout is not None else paper_layout(names.tolist(), base=base)
    all_names = set(names.tolist())
    for group in [*plan.same_set, *(g for pair in plan.transfers for g in pair)]:
        unknown = sorted(set(group) - all_names)
        if unknown:
            raise ValueError(f"datasets {unknown} have no gaits; present: {sorted(all_names)}")

    ticker = _Ticker(2 * n_repeats * len(plan.same_set) + 2 * len(plan.transfers), progress)

    def cv_row(mask: NDArray[np.bool_], y: NDArray[np.str_], labels: tuple[str, ...]) -> LevelScore:
        start = ticker.done
        if np.unique(y[mask]).size < 2:
            ticker.reach(start + n_repeats)
            return _unscored(labels, f"every gait here is labelled {y[mask][0]}; nothing to learn")
        result = repeated_cv(
            features[mask],
            y[mask],
            n_splits=n_splits,
            n_repeats=n_repeats,
            random_state=random_state,
            labels=labels,
            n_jobs=n_jobs,
            progress=lambda k, _total: ticker.reach(start + k),
        )
        return _cv_score(result)

    rows: list[CrossDatasetRow] = []
    n_datasets = len(all_names)
    for group in plan.same_set:
        mask = np.isin(names, group)
        name = "All" if len(group) == n_datasets and n_datasets > 1 else "+".join(group)
        rows.append(
            CrossDatasetRow(
                name=name,
                kind="cv",
                train=group,
                test=group,
                n_train=int(mask.sum()),
                n_test=int(mask.sum()),
                levels5=cv_row(mask, y5, LEVELS5),
                levels3=cv_row(mask, y3, LEVELS3),
            )
        )
    for train_group, test_group in plan.transfers:
        train = np.isin(names, train_group)
        test = np.isin(names, test_group)
        scores = []
        for y, labels in ((y5, LEVELS5), (y3, LEVELS3)):
            scores.append(_transfer_score(features, y, train, test, labels))
            ticker.reach(ticker.done + 1)
        rows.append(
            CrossDatasetRow(
                name=f"{'+'.join(train_group)}->{'+'.join(test_group)}",
                kind="transfer",
                train=train_group,
                test=test_group,
                n_train=int(train.sum()),
                n_test=int(test.sum()),
                levels5=scores[0],
                levels3=scores[1],
            )
        )
    return CrossDatasetTable(tuple(rows), n_splits, n_repeats, random_state)
