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

Because this restates another module's internals, ``compile_model`` checks the compiled model
against the estimators themselves on probe points spanning the training range, and returns
None (serving then calls the estimators) if any prediction differs or any value is off by more
than 1e-9.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import softmax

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
    dual: NDArray[np.float64]
    intercept: NDArray[np.float64]
    starts: NDArray[np.intp]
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
        return cls(
            scaler=_Scaler.of(estimator.scaler_),
            rbf=_Rbf.of(svc.support_vectors_, svc._gamma),
            classes=np.asarray(svc.classes_),
            dual=np.asarray(svc.dual_coef_, np.float64),
            intercept=np.asarray(svc.intercept_, np.float64),
            starts=np.concatenate([[0], np.cumsum(svc.n_support_)]).astype(np.intp),
            temperature=float(estimator.temperature_),
            regressor=regressor,
            centres=centres,
        )

    def _pairs(self, kernel: NDArray[np.float64]) -> NDArray[np.float64]:
        n_classes = self.classes.size
        out = np.empty((kernel.shape[0], n_classes * (n_classes - 1) // 2))
        k = 0
        for i in range(n_classes):
            own = slice(self.starts[i], self.starts[i + 1])
            for j in range(i + 1, n_classes):
                other = slice(self.starts[j], self.starts[j + 1])
                out[:, k] = (
                    kernel[:, own] @ self.dual[j - 1, own]
                    + kernel[:, other] @ self.dual[i, other]
                    + self.intercept[k]
                )
                k += 1
        return out

    def evaluate(
        self, features: NDArray[np.float64]
    ) -> tuple[NDArray[Any], NDArray[np.float64], NDArray[np.float64] | None]:
        """(predicted labels, probabilities in ``classes`` order, score estimate or None)."""
        scaled = self.scaler(features)
        pairs = self._pairs(self.rbf.kernel(scaled))
        n_classes = self.classes.size
        if n_classes == 2:
            predicted = self.classes[(pairs[:, 0] > 0).astype(np.intp)]
            half = pairs[:, 0] / 2.0
            decision = np.column_stack([-half, half])
        else:
            # libsvm's vote gives a tie (d_ij = 0) to j; scikit-learn's ovr transform to i.
            votes = np.zeros((features.shape[0], n_classes))
            ovr_votes = np.zeros((features.shape[0], n_classes))
            sums = np.zeros((features.shape[0], n_classes))
            k = 0
            for i in range(n_classes):
                for j in range(i + 1, n_classes):
                    positive = pairs[:, k] > 0
                    votes[:, i] += positive
                    votes[:, j] += ~positive
                    nonnegative = pairs[:, k] >= 0
                    ovr_votes[:, i] += nonnegative
                    ovr_votes[:, j] += ~nonnegative
                    sums[:, i] += pairs[:, k]
                    sums[:, j] -= pairs[:, k]
                    k += 1
            predicted = self.classes[np.argmax(votes, axis=1)]
            decision = ovr_votes + sums / (3.0 * (np.abs(sums) + 1.0))
        proba: NDArray[np.float64] = softmax(decision / self.temperature, axis=1)
        score = None
        if self.regressor is not None:
            scaler, rbf, dual, intercept = self.regressor
            score = np.clip(rbf.kernel(scaler(features)) @ dual + intercept, -1.0, 1.0)
        elif self.centres is not None:
            score = proba @ self.centres
        return predicted, proba, score


@dataclass(frozen=True, eq=False)
class CompiledModel:
    """The five-level classifier (with its score) and the three-level one, in numpy."""

    level5: _Classifier
    level3: _Classifier | None

    def evaluate(
        self, features: NDArray[np.float64]
    ) -> tuple[NDArray[Any], NDArray[np.float64], NDArray[np.float64], NDArray[Any] | None]:
        """(levels, probabilities in ``level5.classes`` order, scores, three-level levels)."""
        levels, proba, score = self.level5.evaluate(features)
        if score is None:
            raise ValueError("the five-level classifier has no score estimate")
        levels3 = self.level3.evaluate(features)[0] if self.level3 is not None else None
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
        compiled = CompiledModel(
            _Classifier.of(level5), _Classifier.of(level3) if level3 is not None else None
        )
        probes = _probes(level5)
        levels, proba, score, levels3 = compiled.evaluate(probes)
        agrees = (
            np.array_equal(levels, level5.predict(probes))
            and np.allclose(proba, level5.predict_proba(probes), rtol=0, atol=_TOLERANCE)
            and np.allclose(score, level5.score_estimate(probes), rtol=0, atol=_TOLERANCE)
            and (
                level3 is None
                or (levels3 is not None and np.array_equal(levels3, level3.predict(probes)))
            )
        )
    except (AttributeError, ValueError, IndexError, TypeError) as exc:
        logger.warning("model not compiled (%s); serving through the estimators", exc)
        return None
    if not agrees:
        logger.warning("compiled model disagrees with the estimators; serving through them")
        return None
    return compiled
