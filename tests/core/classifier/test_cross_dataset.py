"""The cross-dataset table: the paper's row layout and each row against an independent fit."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import MinMaxScaler
from sklearn.svm import SVC

from service.core.classifier import LEVELS3, LEVELS5, repeated_cv, to_level3
from service.core.classifier.cross_dataset import TableLayout, cross_dataset_table, paper_layout
from tests.core.classifier.conftest import make_level_table

PAPER_ROWS = ["All", "BML+CMU", "BML+ICT", "BML", "BML->CMU", "BML->ICT", "BML->CMU+ICT"]


@pytest.fixture(scope="module")
def three_datasets():
    X, y = make_level_table(sizes=(12, 16, 30, 16, 12), seed=11)
    datasets = np.array(["BML"] * 46 + ["CMU"] * 22 + ["ICT"] * 18)
    return X, y, datasets


@pytest.fixture(scope="module")
def table(three_datasets):
    X, y, datasets = three_datasets
    return cross_dataset_table(X, y, datasets.tolist(), n_repeats=2, random_state=5)


def test_paper_layout_reproduces_the_papers_rows_in_order():
    layout = paper_layout(["CMU"] * 36 + ["ICT"] * 24 + ["BML"] * 119)
    assert layout.same_set == (("BML", "CMU", "ICT"), ("BML", "CMU"), ("BML", "ICT"), ("BML",))
    assert layout.transfers == (
        (("BML",), ("CMU",)),
        (("BML",), ("ICT",)),
        (("BML",), ("CMU", "ICT")),
    )


def test_layout_with_one_dataset_has_one_cross_validated_row():
    layout = paper_layout(["BML"] * 5)
    assert layout == TableLayout(same_set=(("BML",),), transfers=())


def test_layout_base_can_be_chosen_and_must_exist():
    layout = paper_layout(["A"] * 5 + ["B"] * 3, base="B")
    assert layout.same_set == (("B", "A"), ("B",))
    assert layout.transfers == ((("B",), ("A",)),)
    with pytest.raises(ValueError, match="'C' is not among"):
        paper_layout(["A", "B"], base="C")


def test_rows_are_named_like_the_paper(table):
    assert [row.name for row in table.rows] == PAPER_ROWS
    assert table.row("BML").n_train == 46
    assert table.row("BML->CMU+ICT").n_test == 40
    with pytest.raises(KeyError, match="no row 'CMU'"):
        table.row("CMU")


def test_same_set_rows_equal_repeated_cv_on_those_gaits(three_datasets, table):
    X, y, datasets = three_datasets
    mask = np.isin(datasets, ["BML", "ICT"])
    direct5 = repeated_cv(X[mask], y[mask], n_repeats=2, random_state=5, labels=LEVELS5)
    direct3 = repeated_cv(X[mask], to_level3(y[mask]), n_repeats=2, random_state=5, labels=LEVELS3)
    row = table.row("BML+ICT")
    assert row.kind == "cv"
    assert row.levels5.accuracy == direct5.mean_accuracy
    assert row.levels3.accuracy == direct3.mean_accuracy
    np.testing.assert_array_equal(row.levels5.confusion, direct5.confusion)


@pytest.mark.parametrize("test_sets", [("CMU",), ("ICT",), ("CMU", "ICT")])
def test_transfer_rows_equal_a_plain_pipeline_trained_on_bml(three_datasets, table, test_sets):
    X, y, datasets = three_datasets
    train = datasets == "BML"
    test = np.isin(datasets, test_sets)
    for labels, scheme in ((y, "levels5"), (to_level3(y), "levels3")):
        model = make_pipeline(MinMaxScaler((-1, 1)), SVC(kernel="rbf")).fit(X[train], labels[train])
        expected = float(np.mean(model.predict(X[test]) == labels[test]))
        score = getattr(table.row("BML->" + "+".join(test_sets)), scheme)
        assert score.accuracy == expected
        assert score.sd is None
        assert score.confusion.sum() == test.sum()


def test_a_row_with_a_single_level_is_kept_unscored_with_a_note():
    X, y = make_level_table(sizes=(10, 10, 20, 10, 10), seed=2)
    y = y.copy()
    datasets = np.array(["A"] * 40 + ["B"] * 20)
    y[40:] = "N"
    table = cross_dataset_table(X, y, datasets.tolist(), base="B", n_repeats=1)
    row = table.row("B")
    assert row.levels5.accuracy is None
    assert "every gait here is labelled N" in row.levels5.notes[0]
    assert table.row("All").levels5.accuracy is not None


def test_progress_counts_every_repeat_and_transfer(three_datasets):
    X, y, datasets = three_datasets
    seen: list[tuple[int, int]] = []
    cross_dataset_table(
        X, y, datasets.tolist(), n_repeats=2, progress=lambda d, t: seen.append((d, t))
    )
    total = 2 * 2 * 4 + 2 * 3
    assert seen[-1] == (total, total)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)
    assert all(t == total for _, t in seen)


def test_json_and_markdown_forms(table):
    data = table.to_json()
    assert [row["name"] for row in data["rows"]] == PAPER_ROWS  # type: ignore[index]
    assert data["rows"][0]["levels5"]["confusion"]["labels"] == list(LEVELS5)  # type: ignore[index]
    markdown = table.to_markdown()
    assert markdown.splitlines()[0] == "| train / test | gaits | 3 levels (%) | 5 levels (%) |"
    assert "| BML->CMU | 46 -> 22 |" in markdown


def test_mismatched_lengths_and_unknown_datasets_are_refused(three_datasets):
    X, y, datasets = three_datasets
    with pytest.raises(ValueError, match="one row, one label and one dataset per gait"):
        cross_dataset_table(X, y, datasets.tolist()[:-1], n_repeats=1)
    layout = TableLayout(same_set=(("XYZ",),), transfers=())
    with pytest.raises(ValueError, match=r"datasets \['XYZ'\] have no gaits"):
        cross_dataset_table(X, y, datasets.tolist(), layout=layout, n_repeats=1)
