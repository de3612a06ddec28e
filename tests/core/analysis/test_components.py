"""Adjective correlations and PCA against numpy, scipy, scikit-learn and analytic values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from sklearn.decomposition import PCA

from service.core.analysis import adjective_correlations, principal_components


def test_correlations_match_numpy_and_scipy() -> None:
    rng = np.random.default_rng(0)
    means = rng.normal(size=(40, 4)) + rng.normal(size=(40, 1))
    ours = adjective_correlations(means)
    assert ours == pytest.approx(np.corrcoef(means, rowvar=False), abs=1e-12)
    for a in range(4):
        for b in range(4):
            assert ours[a, b] == pytest.approx(
                stats.pearsonr(means[:, a], means[:, b]).statistic, abs=1e-12
            )
    assert np.diag(ours).tolist() == [1.0, 1.0, 1.0, 1.0]


def test_a_constant_item_has_undefined_correlations() -> None:
    means = np.array([[1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 1.0, 5.0], [3.0, 2.0, 2.0, 1.0]])
    ours = adjective_correlations(means)
    assert np.isnan(ours[1]).all() and np.isnan(ours[:, 1]).all()
    assert ours[0, 2] == pytest.approx(np.corrcoef(means[:, 0], means[:, 2])[0, 1])


def test_one_latent_factor_is_recovered() -> None:
    # means = 3 + z w + e with z ~ N(0, 0.64), e ~ N(0, 0.01 I): covariance 0.64 w w' + 0.01 I,
    # eigenvalues 0.65 and 0.01 (three times), so the first share is 0.65 / (0.65 + 0.03) = 0.9559
    rng = np.random.default_rng(1)
    w = np.array([-0.44, -0.57, 0.43, 0.54])
    w = w / np.linalg.norm(w)
    z = rng.normal(scale=0.8, size=20_000)
    means = 3 + np.outer(z, w) + rng.normal(scale=0.1, size=(20_000, 4))
    pca = principal_components(means)
    assert pca.explained_variance_ratio[0] == pytest.approx(0.65 / 0.68, abs=0.003)
    assert pca.first == pytest.approx(w, abs=0.01)
    assert pca.explained_variance[0] == pytest.approx(0.65, rel=0.03)
    assert pca.explained_variance_ratio.sum() == pytest.approx(1.0)


def test_matches_scikit_learn_up_to_orientation() -> None:
    rng = np.random.default_rng(2)
    means = rng.normal(size=(30, 4)) @ rng.normal(size=(4, 4))
    ours = principal_components(means)
    reference = PCA(n_components=4).fit(means)
    assert ours.explained_variance_ratio == pytest.approx(
        reference.explained_variance_ratio_, abs=1e-12
    )
    assert ours.explained_variance == pytest.approx(reference.explained_variance_, rel=1e-10)
    for k in range(4):
        assert np.abs(ours.components[k]) == pytest.approx(
            np.abs(reference.components_[k]), abs=1e-10
        )


def test_dominant_loading_is_made_positive() -> None:
    rng = np.random.default_rng(3)
    z = rng.normal(size=50)
    # dominant falls with z here, so the raw axis may point either way; ours must point up.
    means = np.column_stack([z, z, -z, -z]) + rng.normal(scale=0.05, size=(50, 4))
    first = principal_components(means).first
    assert first[2] > 0 and first[3] > 0 and first[0] < 0 and first[1] < 0
    flipped = principal_components(-means).first
    assert flipped == pytest.approx(first, abs=1e-12)


def test_fewer_than_four_gaits_pad_the_shares() -> None:
    means = np.array([[1.0, 2.0, 3.0, 4.0], [2.0, 1.0, 4.0, 5.0]])
    pca = principal_components(means)
    assert pca.explained_variance_ratio.tolist() == pytest.approx([1.0, 0.0, 0.0, 0.0])
    # The only direction is the difference of the rows, (1, -1, 1, 1) / 2.
    assert pca.first == pytest.approx([0.5, -0.5, 0.5, 0.5])


def test_undefined_pca_is_an_error() -> None:
    with pytest.raises(ValueError, match="all 3 gaits have identical mean answers"):
        principal_components(np.full((3, 4), 2.5))
    with pytest.raises(ValueError, match="at least 2 gaits; got 1"):
        principal_components(np.ones((1, 4)))
    with pytest.raises(ValueError, match=r"shape \(5, 3\); expected \(gaits, 4\)"):
        principal_components(np.ones((5, 3)))
    with pytest.raises(ValueError, match="NaN"):
        adjective_correlations(np.array([[1.0, np.nan, 2.0, 3.0]] * 3))
