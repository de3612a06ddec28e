"""The fitted classifiers evaluated in plain numpy, for serving one gait at a time.

Serving a single gait through scikit-learn costs more in input validation (13 ``check_array``
calls and their dataframe probes for the four estimator calls an answer needs) than in the
arithmetic. ``CompiledModel`` reads the fitted parameters of the ``DominanceClassifier`` pair
once and evaluates the same formulas directly:

* min-max scaling, x' = x * scale + offset (``MinMaxScaler.transform``);
* the RBF kernel K(x', s) = exp(-gamma ||x' - s||^2) against the support vectors, with
  ||x' - s||^2 = x'.x' + s.s - 2 x'.s as libsvm computes it;
* one-versus-one decision values d_ij = sum over SV of class i of a_(j-1),s K + sum over SV of
  class j of a_i,s K + b_ij (scikit-learn's ``dual_coef_``/``intercept_`` layout), libsvm's
  vote (d_ij > 0 votes i, else j; the first class with the most votes wins) for ``predict``,
  and scikit-learn's one-versus-rest transform (votes + confidences / (3 (|confidences| + 1)))
  for the decision function, whose tempered softmax is ``predict_proba``;
* the SVR of the score, K a + b, clipped to [-1, 1].

The pair is fitted on the same features, so its scalers and gammas agree: one kernel against
the stacked support vectors of the five-level SVC, its SVR and the three-level SVC serves all
three, and each SVC's one-versus-one decisions are one product with a (SV, pairs) matrix of its
dual coefficients.

For serving, ``compile_model`` also packs the pair into an ``svm_kernel.SvmKernel`` (the same
formulas in one numba call per request, about a tenth of this numpy version's cost for one
gait) and attaches it as ``kernel``.

Because this restates another module's internals, ``compile_model`` checks the compiled model
(and the kernel) against the estimators themselves on probe points spanning the training
range, and returns None (serving then calls the estimators) if any prediction differs or any
value is off by more than 1e-9 (a kernel that disagrees is left out, the numpy version kept).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.modeling.svm_kernel import SvmKernel

__all__ = ["CompiledModel", "compile_model"]

logger = logging.getLogger(__name__)

_TOLERANCE = 1e-9
_LEVEL_CENTRES5 = {"HS": -0.9, "S": -0.65, "N": 0.0, "D": 0.65, "HD": 0.9}
_LEVEL_CENTRES3 = {"S": -0.75, "N": 0.0, "D": 0.75}


@dataclass(frozen=True, eq=False)
class _Rbf:
    support: NDArray[np.float64]
    support_sq: NDArray[np.float64]
    gamma: float

    @classmethod
    def of(cls, support: NDArray[np.float64], gamma: float) -> _Rbf:
        support = np.ascontiguousarray(support, dtype=np.float64)
        return cls(support, np.einsum("ij,ij->i", support, support), float(gamma))

    def kernel(self, scaled: NDArray[np.float64]) -> NDArray[np.float64]:
        squared = (
            np.einsum("ij,ij->i", scaled, scaled)[:, None]
            + self.support_sq[None, :]
            - 2.0 * scaled @ self.support.T
        )
        kernel: NDArray[np.float64] = np.exp(-self.gamma * squared)
        return kernel


@dataclass(frozen=True, eq=False)
class _Scaler:
    scale: NDArray[np.float64]
    offset: NDArray[np.float64]

    @classmethod
    def of(cls, scaler: Any) -> _Scaler:
        if getattr(scaler, "clip", False):
            raise ValueError("a clipping MinMaxScaler is not compiled")
        return cls(np.asarray(scaler.scale_, np.float64), np.asarray(scaler.min_, np.float64))

    def __call__(self, features: NDArray[np.float64]) -> NDArray[np.float64]:
        scaled: NDArray[np.float64] = features * self.scale + self.offset
        return scaled


@dataclass(frozen=True, eq=False)
class _Classifier:
    scaler: _Scaler
    rbf: _Rbf
    classes: NDArray[Any]
    intercept: NDArray[np.float64]
    weights: NDArray[np.float64]
    first: NDArray[np.float64]
    second: NDArray[np.float64]
    temperature: float
    regressor: tuple[_Scaler, _Rbf, NDArray[np.float64], float] | None
    centres: NDArray[np.float64] | None

    @classmethod
    def of(cls, estimator: Any) -> _Classifier:
        svc = estimator.svc_
        regressor = None
        if getattr(estimator, "regressor_", None) is not None:
            svr = estimator.regressor_.svr_
            regressor = (
                _Scaler.of(estimator.regressor_.scaler_),
                _Rbf.of(svr.support_vectors_, svr._gamma),
                np.asarray(svr.dual_coef_[0], np.float64),
                float(svr.intercept_[0]),
            )
        labels = [str(c) for c in svc.classes_.tolist()]
        centres = None
        if regressor is None:
            table = _LEVEL_CENTRES3 if set(labels) <= set(_LEVEL_CENTRES3) else _LEVEL_CENTRES5
            if set(labels) <= set(table):
                centres = np.array([table[label] for label in labels], dtype=np.float64)
        dual = np.asarray(svc.dual_coef_, np.float64)
        starts = np.concatenate([[0], np.cumsum(svc.n_support_)]).astype(np.intp)
        n_classes = len(labels)
        n_pairs = n_classes * (n_classes - 1) // 2
        weights = np.zeros((dual.shape[1], n_pairs))
        first = np.zeros((n_pairs, n_classes))
        second = np.zeros((n_pairs, n_classes))
        k = 0
        for i in range(n_classes):
            own = slice(starts[i], starts[i + 1])
            for j in range(i + 1, n_classes):
                other = slice(starts[j], starts[j + 1])
                weights[own, k] = dual[j - 1, own]
                weights[other, k] = dual[i, other]
                first[k, i] = second[k, j] = 1.0
                k += 1
        return cls(
            scaler=_Scaler.of(estimator.scaler_),
            rbf=_Rbf.of(svc.support_vectors_, svc._gamma),
            classes=np.asarray(svc.classes_),
            intercept=np.asarray(svc.intercept_, np.float64),
            weights=weights,
            first=first,
            second=second,
            temperature=float(estimator.temperature_),
            regressor=regressor,
            centres=centres,
        )

    def evaluate(
        self,
        features: NDArray[np.float64],
        kernel: NDArray[np.float64] | None = None,
        regressor_kernel: NDArray[np.float64] | None = None,
        *,
        with_score: bool = True,
    ) -> tuple[NDArray[Any], NDArray[np.float64], NDArray[np.float64] | None]:
        """(predicted labels, probabilities in ``classes`` order, score estimate or None).

        ``kernel`` (``regressor_kernel``) is K against the classifier's (the regressor's)
        support vectors when the caller already computed it.
        """
        if kernel is None:
            kernel = self.rbf.kernel(self.scaler(features))
        # d_ij for every pair at once: the dual coefficients laid out as one (SV, pairs) matrix.
        pairs = kernel @ self.weights + self.intercept
        n_classes = self.classes.size
        if n_classes == 2:
            predicted = self.classes[(pairs[:, 0] > 0).astype(np.intp)]
            half = pairs[:, 0] / 2.0
            decision = np.column_stack([-half, half])
        else:
            # libsvm's vote gives a tie (d_ij = 0) to j; scikit-learn's ovr transform to i.
            # first/second: (pairs, classes) indicators of i and j; vote counts are exact.
            positive = (pairs > 0).astype(np.float64)
            nonnegative = (pairs >= 0).astype(np.float64)
            votes = positive @ self.first + (1.0 - positive) @ self.second
            ovr_votes = nonnegative @ self.first + (1.0 - nonnegative) @ self.second
            sums = pairs @ (self.first - self.second)
            predicted = self.classes[np.argmax(votes, axis=1)]
            decision = ovr_votes + sums / (3.0 * (np.abs(sums) + 1.0))
        # scipy.special.softmax's arithmetic, without its array-namespace dispatch.
        tempered = decision / self.temperature
        shifted = np.exp(tempered - tempered.max(axis=1, keepdims=True))
        proba: NDArray[np.float64] = shifted / shifted.sum(axis=1, keepdims=True)
        score = None
        if not with_score:
            pass
        elif self.regressor is not None:
            scaler, rbf, dual, intercept = self.regressor
            if regressor_kernel is None:
                regressor_kernel = rbf.kernel(scaler(features))
            score = np.clip(regressor_kernel @ dual + intercept, -1.0, 1.0)
        elif self.centres is not None:
            score = proba @ self.centres
        return predicted, proba, score


@dataclass(frozen=True, eq=False)
class _SharedKernel:
    """One kernel evaluation for every SVM of the pair: they are fitted on the same features,
    so their scalers and gammas agree, and K against the stacked support vectors is sliced
    into each model's K (instead of three scalings, three products and three exponentials)."""

    scaler: _Scaler
    rbf: _Rbf
    cuts: tuple[int, ...]

    @classmethod
    def of(cls, level5: _Classifier, level3: _Classifier | None) -> _SharedKernel | None:
        rbfs = [level5.rbf]
        scalers = [level5.scaler]
        if level5.regressor is not None:
            scalers.append(level5.regressor[0])
            rbfs.append(level5.regressor[1])
        if level3 is not None:  # only its levels are served, never its score
            scalers.append(level3.scaler)
            rbfs.append(level3.rbf)
        same = all(
            np.array_equal(s.scale, scalers[0].scale)
            and np.array_equal(s.offset, scalers[0].offset)
            for s in scalers
        ) and all(r.gamma == rbfs[0].gamma for r in rbfs)
        if not same:
            return None
        support = np.vstack([r.support for r in rbfs])
        cuts = tuple(np.cumsum([0] + [r.support.shape[0] for r in rbfs]).tolist())
        return cls(scalers[0], _Rbf.of(support, rbfs[0].gamma), cuts)

    def kernels(self, features: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        kernel = self.rbf.kernel(self.scaler(features))
        return [kernel[:, a:b] for a, b in zip(self.cuts[:-1], self.cuts[1:], strict=True)]


@dataclass(frozen=True, eq=False)
class CompiledModel:
    """The five-level classifier (with its score) and the three-level one, in numpy."""

    level5: _Classifier
    level3: _Classifier | None
    shared: _SharedKernel | None = None
    # The same model as one compiled call (``svm_kernel``), when it agreed on the probes.
    kernel: SvmKernel | None = None

    @classmethod
    def of(cls, level5: _Classifier, level3: _Classifier | None) -> CompiledModel:
        return cls(level5, level3, _SharedKernel.of(level5, level3))

    def evaluate(
        self, features: NDArray[np.float64]
    ) -> tuple[NDArray[Any], NDArray[np.float64], NDArray[np.float64], NDArray[Any] | None]:
        """(levels, probabilities in ``level5.classes`` order, scores, three-level levels)."""
        kernel5: NDArray[np.float64] | None = None
        kernel_score: NDArray[np.float64] | None = None
        kernel3: NDArray[np.float64] | None = None
        if self.shared is not None:
            kernels = self.shared.kernels(features)
            kernel5 = kernels.pop(0)
            kernel_score = kernels.pop(0) if self.level5.regressor is not None else None
            kernel3 = kernels.pop(0) if self.level3 is not None else None
        levels, proba, score = self.level5.evaluate(features, kernel5, kernel_score)
        if score is None:
            raise ValueError("the five-level classifier has no score estimate")
        levels3 = None
        if self.level3 is not None:
            levels3 = self.level3.evaluate(features, kernel3, with_score=False)[0]
        return levels, proba, score, levels3


def _probes(estimator: Any, n: int = 64, seed: int = 0) -> NDArray[np.float64]:
    """Points spanning (and a little beyond) the training range of every feature."""
    low = np.asarray(estimator.scaler_.data_min_, np.float64)
    high = np.asarray(estimator.scaler_.data_max_, np.float64)
    span = np.where(high > low, high - low, 1.0)
    rng = np.random.default_rng(seed)
    probes: NDArray[np.float64] = low + span * rng.uniform(-0.1, 1.1, size=(n, low.size))
    return probes


def compile_model(level5: Any, level3: Any) -> CompiledModel | None:
    """Compile the fitted pair, or None when it cannot be compiled or disagrees on probes."""
    try:
        compiled = CompiledModel.of(
            _Classifier.of(level5), _Classifier.of(level3) if level3 is not None else None
        )
        probes = _probes(level5)
        agrees = _agrees(compiled.evaluate(probes), level5, level3, probes)
    except (AttributeError, ValueError, IndexError, TypeError) as exc:
        logger.warning("model not compiled (%s); serving through the estimators", exc)
        return None
    if not agrees:
        logger.warning("compiled model disagrees with the estimators; serving through them")
        return None
    try:
        kernel = SvmKernel.of(level5, level3, compiled.level5.centres)
        out = kernel.evaluate(probes)
        classes3 = level3.classes_ if level3 is not None else None
        kernel_agrees = _agrees(
            (
                level5.classes_[out.level5],
                out.proba,
                out.score,
                classes3[out.level3] if classes3 is not None else None,
            ),
            level5,
            level3,
            probes,
        )
    except (AttributeError, ValueError, IndexError, TypeError) as exc:
        logger.warning("SVM kernel not built (%s); serving the numpy version", exc)
        return compiled
    if not kernel_agrees:
        logger.warning("SVM kernel disagrees with the estimators; serving the numpy version")
        return compiled
    return dataclasses.replace(compiled, kernel=kernel)


def _agrees(
    evaluated: tuple[NDArray[Any], NDArray[np.float64], NDArray[np.float64] | None, Any],
    level5: Any,
    level3: Any,
    probes: NDArray[np.float64],
) -> bool:
    """Do (levels, probabilities, scores, three-level levels) equal the estimators' on probes?"""
    levels, proba, score, levels3 = evaluated
    return bool(
        np.array_equal(levels, level5.predict(probes))
        and np.allclose(proba, level5.predict_proba(probes), rtol=0, atol=_TOLERANCE)
        and score is not None
        and np.allclose(score, level5.score_estimate(probes), rtol=0, atol=_TOLERANCE)
        and (
            level3 is None
            or (levels3 is not None and np.array_equal(levels3, level3.predict(probes)))
        )
    )
