"""One train/test fold of the paper's classifier, computed with exactly the calls SVC makes.

``cross_val_score(make_pipeline(MinMaxScaler((-1, 1)), SVC(kernel="rbf")), ...)`` spends most
of its time outside the solver: cloning, validating, routing metadata and scoring, about 3 ms
of a 4-8 ms fold. This module does the same arithmetic with none of that: the min-max scaling
as ``MinMaxScaler.fit_transform`` computes it, ``gamma="scale"`` as ``SVC.fit`` computes it, and
the very same libsvm ``fit``/``predict`` functions with the arguments ``SVC`` passes. The
predictions are therefore bit-identical to the pipeline's, not merely close (the tests compare
them fold by fold against plain scikit-learn). libsvm releases the GIL, so folds also run in
parallel threads without process start-up cost.

scikit-learn's ``svm._libsvm`` is a private module: the equality tests in
tests/core/classifier/test_protocol.py fail if a future release changes its arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sklearn.svm import _libsvm

__all__ = [
    "FoldOutcome",
    "fit_predict_fold",
    "minmax_scale_pair",
    "scale_gamma",
]

# SVC's defaults for everything the paper leaves at its default (METHOD.md section 4).
_C_SVC = 0  # libsvm's svm_type for C-SVC, LIBSVM_IMPL.index("c_svc")
_DEGREE = 3
_COEF0 = 0.0
_NU = 0.5
_EPSILON = 0.1
_TOL = 1e-3
_SHRINKING = True
_MAX_ITER = -1
# The kernel cache only changes how often libsvm recomputes a column, never its value.
_CACHE_MB = 200.0
_EMPTY = np.empty(0, dtype=np.float64)


def minmax_scale_pair(
    train: NDArray[np.float64], test: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Scale to [-1, 1] by the training set's per-feature min and max, as MinMaxScaler does.

    Notes
    -----
    x' = x * s + m with s = 2 / (max - min) and m = -1 - min * s, fitted on ``train`` only
    (METHOD.md section 4). A range below ten machine epsilons counts as 1, exactly like
    scikit-learn's ``_handle_zeros_in_scale``, so the floating-point results are identical.
    """
    data_min = train.min(axis=0)
    data_range = train.max(axis=0) - data_min
    data_range[data_range < 10 * np.finfo(np.float64).eps] = 1.0
    scale = 2.0 / data_range
    offset = -1.0 - data_min * scale
    train_scaled = train * scale
    train_scaled += offset
    test_scaled = test * scale
    test_scaled += offset
    return train_scaled, test_scaled


def scale_gamma(train_scaled: NDArray[np.float64]) -> float:
    """``gamma="scale"``: 1 / (n_features * Var(X)) over all entries of the scaled training set."""
    variance = train_scaled.var()
    return 1.0 / (train_scaled.shape[1] * variance) if variance != 0 else 1.0


@dataclass(frozen=True)
class FoldOutcome:
    """Predicted class indices (into the fold's training classes) and those classes' codes."""

    predicted_codes: NDArray[np.intp]
    single_class: bool


def fit_predict_fold(
    x_train: NDArray[np.float64],
    codes_train: NDArray[np.intp],
    x_test: NDArray[np.float64],
    *,
    C: float = 1.0,
    gamma: float | str = "scale",
) -> FoldOutcome:
    """Fit min-max + RBF SVC on one training fold and predict its test fold.

    Parameters
    ----------
    x_train : ndarray, shape (n_train, n_features), float64
    codes_train : ndarray of int, shape (n_train,)
        Labels as integer codes (any non-negative integers).
    x_test : ndarray, shape (n_test, n_features), float64
    C : float
        SVC's regularisation parameter (paper: the default 1.0).
    gamma : "scale" or float
        RBF width; "scale" is SVC's default 1 / (n_features * Var(scaled X)).

    Returns
    -------
    FoldOutcome
        ``predicted_codes`` in the same code space as ``codes_train``. When the training fold
        holds a single class (possible only outside stratified splitting), every test gait is
        given that class and ``single_class`` is True; SVC itself would refuse to fit.
    """
    present, y_train = np.unique(codes_train, return_inverse=True)
    if present.size < 2:
        return FoldOutcome(
            predicted_codes=np.full(x_test.shape[0], present[0], dtype=np.intp),
            single_class=True,
        )
    train_scaled, test_scaled = minmax_scale_pair(x_train, x_test)
    # SVC sets libsvm's global verbosity before every fit; without it libsvm prints its log.
    _libsvm.set_verbosity_wrap(0)
    gamma_value = scale_gamma(train_scaled) if gamma == "scale" else float(gamma)
    (support, vectors, n_support, dual_coef, intercept, prob_a, prob_b, _status, _n_iter) = (
        _libsvm.fit(
            train_scaled,
            y_train.astype(np.float64),
            svm_type=_C_SVC,
            sample_weight=_EMPTY,
            # SVC passes compute_class_weight(None, ...) = ones, not an empty array.
            class_weight=np.ones(present.size, dtype=np.float64),
            kernel="rbf",
            C=float(C),
            nu=_NU,
            probability=0,
            degree=_DEGREE,
            shrinking=_SHRINKING,
            tol=_TOL,
            cache_size=_CACHE_MB,
            coef0=_COEF0,
            gamma=gamma_value,
            epsilon=_EPSILON,
            max_iter=_MAX_ITER,
            random_seed=0,  # only used for libsvm's probability estimates, which are off
        )
    )
    predicted = _libsvm.predict(
        test_scaled,
        support,
        vectors,
        n_support,
        dual_coef,
        intercept,
        prob_a,
        prob_b,
        svm_type=_C_SVC,
        kernel="rbf",
        degree=_DEGREE,
        coef0=_COEF0,
        gamma=gamma_value,
        cache_size=_CACHE_MB,
    )
    return FoldOutcome(predicted_codes=present[predicted.astype(np.intp)], single_class=False)
