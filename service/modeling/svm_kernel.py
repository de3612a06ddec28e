"""The served SVMs of one model in a single compiled call per request (numba).

``compiled.CompiledModel`` evaluates the fitted pair in numpy: some thirty array calls, whose
overhead (about 50 microseconds) is most of a single gait's classification. ``SvmKernel`` packs
the same fitted parameters into plain arrays once and evaluates everything an answer needs in one
kernel call, gait by gait, in libsvm's own order of operations:

* min-max scaling x' = x * scale + offset (``MinMaxScaler.transform``), and the largest |x'| of
  the five-level scaler (the range-warning test);
* the RBF kernel K(x', s) = exp(-gamma ((x'.x' + s.s) - 2 x'.s)) against each SVM's support
  vectors, the dot products summed in order as libsvm's ``dot`` sums them;
* one-versus-one decision values d_ij = sum over the SV of class i of a_(j-1),s K
  + sum over the SV of class j of a_i,s K + b_ij (libsvm's loop; scikit-learn's ``dual_coef_``
  and ``intercept_`` = -rho), libsvm's vote for the levels (d_ij > 0 votes i, else j; the first
  class with the most votes wins), and scikit-learn's one-versus-rest transform
  (votes + confidences / (3 (|confidences| + 1)), a tie d_ij = 0 counting for i) whose tempered
  softmax is ``predict_proba``; a two-class SVC (scikit-learn negates its coefficients) predicts
  the second class for d > 0 and has the columns (-d/2, d/2);
* the score: the SVR K a + b clipped to [-1, 1], or without one the probabilities weighted by the
  level centres.

The values agree with scikit-learn's to rounding (exp and the order of the softmax sums differ
from numpy's by an ulp or so); ``compiled.compile_model`` checks them against the estimators
before serving them. numba is imported when a kernel is first built.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.compiling import njit_kernel
from service.core.per_thread import PerThreadCache

__all__ = ["SvmKernel", "SvmOutputs"]


def _scaled_kernel_py(
    x: NDArray[np.float64],
    scaling: NDArray[np.float64],
    support: NDArray[np.float64],
    support_sq: NDArray[np.float64],
    gamma: float,
    scaled: NDArray[np.float64],
    kernel: NDArray[np.float64],
) -> float:
    """Scale x into ``scaled`` (scaling rows: scale, offset), K against ``support`` into
    ``kernel``; returns the largest |x'|."""
    n_features = x.size
    xx = 0.0
    extent = 0.0
    for f in range(n_features):
        value = x[f] * scaling[0, f] + scaling[1, f]
        scaled[f] = value
        xx += value * value
        extent = max(extent, abs(value))
    for s in range(support.shape[0]):
        dot = 0.0
        for f in range(n_features):
            dot += scaled[f] * support[s, f]
        kernel[s] = math.exp(-gamma * ((xx + support_sq[s]) - 2.0 * dot))
    return extent


def _pair_decisions_py(
    kernel: NDArray[np.float64],
    starts: NDArray[np.int64],
    dual: NDArray[np.float64],
    intercept: NDArray[np.float64],
    pairs: NDArray[np.float64],
) -> None:
    """d_ij of every pair i < j, in scikit-learn's pair order, into ``pairs``."""
    n_classes = starts.size - 1
    k = 0
    for i in range(n_classes):
        for j in range(i + 1, n_classes):
            total = 0.0
            for s in range(starts[i], starts[i + 1]):
                total += dual[j - 1, s] * kernel[s]
            for s in range(starts[j], starts[j + 1]):
                total += dual[i, s] * kernel[s]
            pairs[k] = total + intercept[k]
            k += 1


def _vote_py(pairs: NDArray[np.float64], n_classes: int, votes: NDArray[np.float64]) -> int:
    """libsvm's predicted class index from the pair decisions."""
    if n_classes == 2:
        return 1 if pairs[0] > 0 else 0
    votes[:n_classes] = 0.0
    k = 0
    for i in range(n_classes):
        for j in range(i + 1, n_classes):
            if pairs[k] > 0:
                votes[i] += 1.0
            else:
                votes[j] += 1.0
            k += 1
    best = 0
    for c in range(1, n_classes):
        if votes[c] > votes[best]:
            best = c
    return best


def _evaluate_py(
    features: NDArray[np.float64],
    scaling5: NDArray[np.float64],
    support5: NDArray[np.float64],
    support_sq5: NDArray[np.float64],
    gamma5: float,
    starts5: NDArray[np.int64],
    dual5: NDArray[np.float64],
    intercept5: NDArray[np.float64],
    temperature: float,
    centres: NDArray[np.float64],
    scaling_r: NDArray[np.float64],
    support_r: NDArray[np.float64],
    support_sq_r: NDArray[np.float64],
    gamma_r: float,
    dual_r: NDArray[np.float64],
    intercept_r: float,
    scaling3: NDArray[np.float64],
    support3: NDArray[np.float64],
    support_sq3: NDArray[np.float64],
    gamma3: float,
    starts3: NDArray[np.int64],
    dual3: NDArray[np.float64],
    intercept3: NDArray[np.float64],
    level5: NDArray[np.int64],
    proba: NDArray[np.float64],
    decision: NDArray[np.float64],
    score: NDArray[np.float64],
    level3: NDArray[np.int64],
    extent: NDArray[np.float64],
) -> None:
    """Every gait's answer arrays (see ``SvmKernel.evaluate``). An empty ``support_r`` means
    no regressor (the score is then proba . centres), an empty ``starts3`` no three-level SVC."""
    n_gaits, n_features = features.shape
    n_classes = starts5.size - 1
    n_classes3 = starts3.size - 1
    scaled = np.empty(n_features)
    kernel = np.empty(max(support5.shape[0], support_r.shape[0], support3.shape[0]))
    pairs = np.empty(max(intercept5.size, intercept3.size, 1))
    votes = np.empty(max(n_classes, n_classes3, 1))
    sums = np.empty(n_classes)
    for n in range(n_gaits):
        x = features[n]
        extent[n] = _jit_scaled_kernel(x, scaling5, support5, support_sq5, gamma5, scaled, kernel)
        _jit_pair_decisions(kernel, starts5, dual5, intercept5, pairs)
        level5[n] = _jit_vote(pairs, n_classes, votes)
        # scikit-learn's one-versus-rest decision function (two classes: (-d/2, d/2)).
        if n_classes == 2:
            half = pairs[0] / 2.0
            decision[n, 0] = -half
            decision[n, 1] = half
        else:
            votes[:n_classes] = 0.0
            sums[:] = 0.0
            k = 0
            for i in range(n_classes):
                for j in range(i + 1, n_classes):
                    d = pairs[k]
                    if d >= 0:
                        votes[i] += 1.0
                    else:
                        votes[j] += 1.0
                    sums[i] += d
                    sums[j] -= d
                    k += 1
            for c in range(n_classes):
                decision[n, c] = votes[c] + sums[c] / (3.0 * (abs(sums[c]) + 1.0))
        # softmax(decision / temperature), scipy's arithmetic.
        top = -np.inf
        for c in range(n_classes):
            top = max(top, decision[n, c] / temperature)
        total = 0.0
        for c in range(n_classes):
            proba[n, c] = math.exp(decision[n, c] / temperature - top)
            total += proba[n, c]
        for c in range(n_classes):
            proba[n, c] = proba[n, c] / total
        if support_r.shape[0] > 0:
            _jit_scaled_kernel(x, scaling_r, support_r, support_sq_r, gamma_r, scaled, kernel)
            value = 0.0
            for s in range(support_r.shape[0]):
                value += dual_r[s] * kernel[s]
            score[n] = min(max(value + intercept_r, -1.0), 1.0)
        else:
            value = 0.0
            for c in range(n_classes):
                value += proba[n, c] * centres[c]
            score[n] = min(max(value, -1.0), 1.0)
        if n_classes3 > 0:
            _jit_scaled_kernel(x, scaling3, support3, support_sq3, gamma3, scaled, kernel)
            _jit_pair_decisions(kernel, starts3, dual3, intercept3, pairs)
            level3[n] = _jit_vote(pairs, n_classes3, votes)
        else:
            level3[n] = -1


_jit_scaled_kernel: Any = None
_jit_pair_decisions: Any = None
_jit_vote: Any = None
_jit_evaluate: Any = None
_build_lock = threading.Lock()


def _kernels() -> Any:
    """Compile (or load from numba's cache) the kernels, callees first; returns the evaluator."""
    global _jit_scaled_kernel, _jit_pair_decisions, _jit_vote, _jit_evaluate
    if _jit_evaluate is not None:
        return _jit_evaluate
    with _build_lock:
        if _jit_evaluate is None:
            def jit(function: Any) -> Any:
                return njit_kernel(function, nogil=True, error_model="numpy")

            _jit_scaled_kernel = jit(_scaled_kernel_py)
            _jit_pair_decisions = jit(_pair_decisions_py)
            _jit_vote = jit(_vote_py)
            _jit_evaluate = jit(_evaluate_py)
    return _jit_evaluate


@dataclass(frozen=True)
class SvmOutputs:
    """What ``SvmKernel.evaluate`` gives for N gaits."""

    level5: NDArray[np.int64]  # index into the five-level SVC's classes
    proba: NDArray[np.float64]  # (N, classes): predict_proba
    decision: NDArray[np.float64]  # (N, classes): the one-versus-rest decision values
    score: NDArray[np.float64]  # clipped to [-1, 1]
    level3: NDArray[np.int64]  # index into the three-level SVC's classes, -1 without one
    extent: NDArray[np.float64]  # largest |x'| under the five-level scaler


def _svc_arrays(svc: Any, scaler: Any) -> tuple[Any, ...]:
    """(scaling, support, support_sq, gamma, starts, dual, intercept) of a fitted SVC."""
    support = np.ascontiguousarray(svc.support_vectors_, dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum(svc.n_support_)]).astype(np.int64)
    return (
        _scaling(scaler),
        support,
        np.einsum("ij,ij->i", support, support),
        float(svc._gamma),
        starts,
        np.ascontiguousarray(svc.dual_coef_, dtype=np.float64),
        np.ascontiguousarray(svc.intercept_, dtype=np.float64),
    )


def _scaling(scaler: Any) -> NDArray[np.float64]:
    if getattr(scaler, "clip", False):
        raise ValueError("a clipping MinMaxScaler is not compiled")
    return np.ascontiguousarray(np.vstack([scaler.scale_, scaler.min_]), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class SvmKernel:
    """The packed parameters of a ``DominanceClassifier`` pair and their compiled evaluation."""

    arguments: tuple[Any, ...]
    n_classes: int

    @classmethod
    def of(cls, level5: Any, level3: Any, centres: NDArray[np.float64] | None) -> SvmKernel:
        """Pack the fitted pair; ``centres`` (per five-level class) gives the score when the
        five-level classifier has no regressor."""
        five = _svc_arrays(level5.svc_, level5.scaler_)
        n_classes = five[4].size - 1
        regressor = getattr(level5, "regressor_", None)
        if regressor is not None:
            svr = regressor.svr_
            support = np.ascontiguousarray(svr.support_vectors_, dtype=np.float64)
            score_args: tuple[Any, ...] = (
                np.zeros(n_classes),
                _scaling(regressor.scaler_),
                support,
                np.einsum("ij,ij->i", support, support),
                float(svr._gamma),
                np.ascontiguousarray(svr.dual_coef_[0], dtype=np.float64),
                float(svr.intercept_[0]),
            )
        else:
            if centres is None:
                raise ValueError("the five-level classifier has no score estimate")
            n_features = five[1].shape[1]
            score_args = (
                np.ascontiguousarray(centres, dtype=np.float64),
                np.zeros((2, n_features)),
                np.zeros((0, n_features)),
                np.zeros(0),
                1.0,
                np.zeros(0),
                0.0,
            )
        if level3 is not None:
            three = _svc_arrays(level3.svc_, level3.scaler_)
        else:
            n_features = five[1].shape[1]
            three = (
                np.zeros((2, n_features)),
                np.zeros((0, n_features)),
                np.zeros(0),
                1.0,
                np.zeros(1, dtype=np.int64),  # no classes
                np.zeros((0, 0)),
                np.zeros(0),
            )
        arguments = (*five, float(level5.temperature_), *score_args, *three)
        return cls(arguments, n_classes)

    @classmethod
    def placeholder(cls, n_features: int) -> SvmKernel:
        """A kernel of two classes with one support vector each, every SVM present: nothing to
        serve, but its arguments have the types of a fitted pair's, so evaluating it compiles
        (or loads) exactly the kernel that serving runs (``warmup``)."""
        support = np.zeros((2, n_features))
        svc = (
            np.zeros((2, n_features)),
            support,
            np.zeros(2),
            1.0,
            np.array([0, 1, 2], dtype=np.int64),
            np.zeros((1, 2)),
            np.zeros(1),
        )
        score = (
            np.zeros(2),
            np.zeros((2, n_features)),
            support,
            np.zeros(2),
            1.0,
            np.zeros(2),
            0.0,
        )
        return cls((*svc, 1.0, *score, *svc), n_classes=2)

    def evaluate(self, features: NDArray[np.float64], *, reuse: bool = False) -> SvmOutputs:
        """The answer arrays of a (N, n_features) feature matrix (finite values).

        With ``reuse`` the arrays are this thread's, overwritten by its next such call: for a
        caller that reads them at once (a request), sparing six allocations per call.
        """
        evaluate = _kernels()
        features = np.ascontiguousarray(features, dtype=np.float64)
        n_gaits = features.shape[0]
        key = (n_gaits, self.n_classes)
        outputs = _reused_outputs.get(key) if reuse else _new_outputs(key)
        evaluate(
            features,
            *self.arguments,
            outputs.level5,
            outputs.proba,
            outputs.decision,
            outputs.score,
            outputs.level3,
            outputs.extent,
        )
        return outputs



def _new_outputs(shape: tuple[int, int]) -> SvmOutputs:
    """Empty answer arrays for ``(n_gaits, n_classes)``."""
    n_gaits, n_classes = shape
    return SvmOutputs(
        level5=np.empty(n_gaits, dtype=np.int64),
        proba=np.empty((n_gaits, n_classes)),
        decision=np.empty((n_gaits, n_classes)),
        score=np.empty(n_gaits),
        level3=np.empty(n_gaits, dtype=np.int64),
        extent=np.empty(n_gaits),
    )


# This thread's answer arrays per (n_gaits, n_classes), for ``evaluate(reuse=True)``.
_reused_outputs: PerThreadCache[tuple[int, int], SvmOutputs] = PerThreadCache(_new_outputs)
