"""Level names, the three-level mapping and confusion matrices, by hand."""

from __future__ import annotations

import numpy as np
import pytest

from service.core.classifier import LEVELS3, LEVELS5, to_level3
from service.core.classifier.confusion import confusion_counts, confusion_to_json, row_normalised
from service.core.classifier.labels import level_order_for


def test_three_levels_merge_the_extremes():
    np.testing.assert_array_equal(to_level3(["HS", "S", "N", "D", "HD"]), ["S", "S", "N", "D", "D"])


def test_three_level_mapping_refuses_unknown_labels():
    with pytest.raises(ValueError, match=r"labels \['X'\] are not five-level labels"):
        to_level3(["N", "X"])


@pytest.mark.parametrize(
    ("labels", "expected"),
    [
        (["N", "S", "D"], LEVELS3),
        (["N", "HD"], LEVELS5),
        (["HS", "S", "N", "D", "HD"], LEVELS5),
        ([2, 0, 1], (0, 1, 2)),
        (["b", "a"], ("a", "b")),
    ],
)
def test_display_order(labels, expected):
    assert level_order_for(labels) == expected


def test_confusion_counts_by_hand():
    # true:      0 0 1 2 2 2
    # predicted: 0 1 1 2 0 2
    counts = confusion_counts([0, 0, 1, 2, 2, 2], [0, 1, 1, 2, 0, 2], 3)
    np.testing.assert_array_equal(counts, [[1, 1, 0], [0, 1, 0], [1, 0, 2]])
    np.testing.assert_allclose(
        row_normalised(counts), [[0.5, 0.5, 0], [0, 1, 0], [1 / 3, 0, 2 / 3]]
    )


def test_a_level_that_never_occurs_has_a_zero_row_not_nan():
    counts = confusion_counts([0, 0], [0, 1], 3)
    normalised = row_normalised(counts)
    np.testing.assert_array_equal(normalised[2], [0.0, 0.0, 0.0])
    assert np.isfinite(normalised).all()


def test_confusion_json_and_shape_check():
    counts = confusion_counts([0, 1], [1, 1], 2)
    assert confusion_to_json(counts, ("S", "D")) == {
        "labels": ["S", "D"],
        "counts": [[0, 1], [0, 1]],
    }
    with pytest.raises(ValueError, match=r"shape \(2,\) but predictions \(3,\)"):
        confusion_counts([0, 1], [0, 1, 1], 2)
