"""One train/test fold of the paper's classifier, computed with exactly the calls SVC makes.

``cross_val_score(make_pipeline(MinMaxScaler((-1, 1)), SVC(kernel="rbf")), ...)`` spends most
of its time outside the solver: cloning, validating, routing metadata and scoring, about 3 ms
of a 4-8 ms fold. This module does the same arithmetic with none of that: the min-max scaling
as ``MinMaxScaler.fit_transform`` computes it, ``gamma="scale"`` as ``SVC.fit`` computes it, and
the very same libsvm ``fit``/``predict`` functions with the arguments ``SVC`` passes. The
predictions are therefore bit-identical to the pipeline's, not merely close (the tests compare
them fold by fold against plain scikit-learn). libsvm releases the GIL, so folds also run in
parallel threads without process start-up cost.

The optional ``"gram"`` engine hands libsvm a precomputed RBF Gram matrix instead (numpy
computes all kernel values of a fold at once; libsvm otherwise computes them one BLAS call per
pair). It is about 1.5x faster per fold, but its kernel values are rounded differently in the
last bits, so equality with scikit-learn is verified (tests, and the benchmark over every fold)
rather than guaranteed by construction: a test gait whose decision value is within about
1e-12 of a class boundary could in principle flip.

scikit-learn's ``svm._libsvm`` is a private module: the equality tests in
tests/core/classifier/test_protocol.py fail if a future release changes its arguments.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from sklearn.svm import _libsvm

from service.core.classifier.scaling import negligible_range

__all__ = [
    "ENGINES",
    "Engine",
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

Engine = Literal["exact", "gram"]
ENGINES: tuple[str, ...] = ("exact", "gram")


def minmax_scale_pair(
    train: NDArray[np.float64], test: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Scale to [-1, 1] by the training set's per-feature min and max, as MinMaxScaler does.

    Notes
    -----
    x' = x * s + m with s = 2 / (max - min) and m = -1 - min * s, fitted on ``train`` only
    (METHOD.md section 4). A range below ten machine epsilons counts as 1, exactly like
    scikit-learn's ``_handle_zeros_in_scale``, so the floating-point results are identical; so
    does a negligible range (``scaling.negligible_range``: at most 1e-9 * max(1, max |x|)),
    the rule ``DominanceClassifier`` adds, so that both scale every feature alike.
    """
    data_min = train.min(axis=0)
    data_max = train.max(axis=0)
    data_range = data_max - data_min
    data_range[negligible_range(data_min, data_max)] = 1.0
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


def _rbf_gram(
    train: NDArray[np.float64], test: NDArray[np.float64], gamma: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """K[i, j] = exp(-gamma |a_i - b_j|^2) for train x train and test x train.

    |a - b|^2 = |a|^2 + |b|^2 - 2 a.b, clipped at 0 against rounding; the training diagonal is
    set to exactly 1, as libsvm's own RBF gives exp(-gamma * 0).
    """
    train_sq = np.einsum("ij,ij->i", train, train)
    test_sq = np.einsum("ij,ij->i", test, test)
    gram = train_sq[:, None] + train_sq[None, :] - 2.0 * (train @ train.T)
    cross = test_sq[:, None] + train_sq[None, :] - 2.0 * (test @ train.T)
    for block in (gram, cross):
        np.maximum(block, 0.0, out=block)
        block *= -gamma
        np.exp(block, out=block)
    np.fill_diagonal(gram, 1.0)
    return np.ascontiguousarray(gram), np.ascontiguousarray(cross)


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
    engine: Engine = "exact",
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
    engine : {"exact", "gram"}
        "exact" (default) makes SVC's own libsvm calls; "gram" passes a precomputed kernel
        (see the module notes).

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
    if engine == "gram":
        fit_input, predict_input = _rbf_gram(train_scaled, test_scaled, gamma_value)
        kernel = "precomputed"
    elif engine == "exact":
        fit_input, predict_input, kernel = train_scaled, test_scaled, "rbf"
    else:
        raise ValueError(f"engine is {engine!r}; expected one of {ENGINES}")
    (support, vectors, n_support, dual_coef, intercept, prob_a, prob_b, _status, _n_iter) = (
        _libsvm.fit(
            fit_input,
            y_train.astype(np.float64),
            svm_type=_C_SVC,
            sample_weight=_EMPTY,
            # SVC passes compute_class_weight(None, ...) = ones, not an empty array.
            class_weight=np.ones(present.size, dtype=np.float64),
            kernel=kernel,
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
        predict_input,
        support,
        vectors,
        n_support,
        dual_coef,
        intercept,
        prob_a,
        prob_b,
        svm_type=_C_SVC,
        kernel=kernel,
        degree=_DEGREE,
        coef0=_COEF0,
        gamma=gamma_value,
        cache_size=_CACHE_MB,
    )
    return FoldOutcome(predicted_codes=present[predicted.astype(np.intp)], single_class=False)
