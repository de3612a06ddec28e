"""The paper's dominance classifier as a scikit-learn estimator (METHOD.md section 4)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar
from scipy.special import log_softmax, softmax
from sklearn.base import BaseEstimator, ClassifierMixin, RegressorMixin
from sklearn.model_selection import StratifiedKFold
from sklearn.svm import SVC, SVR
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from service.core.classifier.labels import LEVELS3, LEVELS5
from service.core.classifier.scaling import fit_minmax, scaled_extent

__all__ = ["LEVEL_CENTRES3", "LEVEL_CENTRES5", "DominanceClassifier", "DominanceRegressor"]

# Midpoints of the level bands of METHOD.md section 2, used by ``score_estimate`` when no
# continuous scores were given to ``fit``.
LEVEL_CENTRES5: dict[str, float] = {"HS": -0.9, "S": -0.65, "N": 0.0, "D": 0.65, "HD": 0.9}
LEVEL_CENTRES3: dict[str, float] = {"S": -0.75, "N": 0.0, "D": 0.75}

# Bounds of the fitted softmax temperature. The lower bound keeps probabilities away from
# exactly 0 and 1 when a small calibration set happens to be separated perfectly (which would
# drive the maximum-likelihood temperature to zero and make every answer certain).
_MIN_TEMPERATURE = 0.1
_MAX_TEMPERATURE = 100.0


def _ovr_scores(decision: NDArray[np.float64]) -> NDArray[np.float64]:
    """Decision values as one column per class (binary SVC gives one signed column)."""
    if decision.ndim == 1:
        half = decision / 2.0
        return np.column_stack([-half, half])
    return decision


class DominanceClassifier(ClassifierMixin, BaseEstimator):
    """Min-max scaling to [-1, 1], then an RBF SVM with a one-versus-rest decision function.

    Parameters
    ----------
    C : float, default=1.0
        SVC's regularisation (the paper keeps the default).
    gamma : {"scale", "auto"} or float, default="scale"
        SVC's RBF width (the paper keeps the default "scale").
    calibration_folds : int, default=5
        Folds of the internal cross-validation that fits the probability temperature. Reduced
        to the smallest class size; below 2 the temperature stays 1.
    random_state : int, RandomState or None, default=0
        Shuffles the calibration folds; the classifier itself is deterministic.

    Attributes
    ----------
    scaler_ : MinMaxScaler
        Fitted on the training data only, ``feature_range=(-1, 1)``, near-constant features
        made constant (``scaling.fit_minmax``; see Notes).
    svc_ : SVC
        ``SVC(kernel="rbf", decision_function_shape="ovr", C=C, gamma=gamma)`` on scaled data.
    classes_ : ndarray
        The labels, sorted (scikit-learn's order; see ``labels.LEVELS5`` for display order).
    temperature_ : float
        Softmax temperature of ``predict_proba``.
    regressor_ : DominanceRegressor or None
        Fitted when ``fit`` received continuous ``scores``.
    n_features_in_ : int

    Notes
    -----
    Paper, sections 4.2 and 6; METHOD.md section 4. ``predict`` is exactly the paper's
    ``SVC.predict`` (libsvm's one-versus-one vote) on min-max-scaled features,
    x' = 2 (x - min) / (max - min) - 1 with the training set's min and max.

    Near-constant features (an addition): a feature whose training range is at most
    1e-9 * max(1, max |x|) is scaled as ``MinMaxScaler`` scales an exactly constant one (range
    taken as 1), so floating-point noise in a feature that does not really vary can never
    become a scale of 1e13 (QA item 1). On data without such features the scaling, and hence
    every prediction, is bit-identical to ``make_pipeline(MinMaxScaler((-1, 1)), SVC())``; the
    protocol's own scaling (``libsvm_folds.minmax_scale_pair``) applies the same rule.

    Inputs outside the training range (paper mode, no clipping): x' is then beyond [-1, 1] and
    the RBF kernel exp(-gamma |x' - s|^2) decays towards 0 for every support vector s, so the
    decision values shrink to the intercepts and the answer says little about the gait. Nothing
    is clipped; ``extrapolation(X)`` gives |x'| per gait and feature so a caller can report it
    (``extrapolation.range_warnings`` words it).

    Five and three levels: the paper evaluates a five-level and a three-level classifier, each
    an SVM trained on its own labels (the three-level labels merge HS+S and D+HD). Served side
    by side, their answers can disagree (say level "S" from the five-level SVM and level3 "N"
    from the three-level one): the three-level SVM is not derived from the five-level one.
    Neither is the summed five-level probability p(HS)+p(S) vs p(N) vs p(D)+p(HD): its argmax
    can disagree with the five-level argmax too (p = 0.3, 0.3, 0.4, 0, 0 gives level N but
    merged S), so deriving it would not remove disagreement, and it would replace the paper's
    three-level classifier, whose accuracy the paper reports, by another one.

    Probabilities (an addition): p = softmax(f(x) / T), with f the SVC's one-versus-rest
    decision function (for two classes, the columns -d/2 and d/2 of the signed distance d, so
    p1 = 1 / (1 + exp(-d / T))). T minimises the log-loss of out-of-fold decision values from
    a stratified ``calibration_folds``-fold cross-validation of the same classifier, bounded to
    [0.1, 100]. Unlike libsvm's Platt scaling (deprecated in scikit-learn 1.9) this is monotone
    in the decision function, so argmax p equals argmax f, which equals ``predict`` except
    where one-versus-one votes tie (libsvm then takes the first class; f breaks the tie by
    confidence). Too few gaits per class for two folds: T = 1, an uncalibrated softmax.

    Continuous estimate (an addition): ``score_estimate`` returns the dominance score r in
    [-1, 1]. With ``fit(X, y, scores=r)`` it is a ``DominanceRegressor`` (min-max + RBF SVR on
    r, clipped to [-1, 1]); without scores it is the probability-weighted mean of the level
    band midpoints (HS -0.9, S -0.65, N 0, D 0.65, HD 0.9; three levels: S -0.75, N 0, D 0.75).
    """

    def __init__(
        self,
        *,
        C: float = 1.0,
        gamma: str | float = "scale",
        calibration_folds: int = 5,
        random_state: Any = 0,
    ) -> None:
        self.C = C
        self.gamma = gamma
        self.calibration_folds = calibration_folds
        self.random_state = random_state

    def _new_svc(self) -> SVC:
        return SVC(kernel="rbf", decision_function_shape="ovr", C=self.C, gamma=self.gamma)

    def fit(
        self, X: ArrayLike, y: ArrayLike, scores: ArrayLike | None = None
    ) -> DominanceClassifier:
        """Fit the scaler and the SVC; fit the probability temperature; optionally the regressor.

        Parameters
        ----------
        X : array_like, shape (n_gaits, n_features)
        y : array_like, shape (n_gaits,)
            Level labels (or any class labels).
        scores : array_like, shape (n_gaits,), optional
            The continuous dominance score r in [-1, 1] of each gait, for ``score_estimate``.

        Returns
        -------
        self
        """
        data: NDArray[np.float64]
        target: NDArray[Any]
        data, target = validate_data(self, X, y, dtype=np.float64)
        check_classification_targets(target)
        classes, counts = np.unique(target, return_counts=True)
        if classes.size < 2:
            raise ValueError(
                f"y has one class only ({classes.tolist()[0]!r}, {counts[0]} gaits); "
                "the classifier needs at least two classes"
            )
        if isinstance(self.calibration_folds, bool) or not isinstance(
            self.calibration_folds, int | np.integer
        ):
            raise ValueError(
                f"calibration_folds is {self.calibration_folds!r}; expected an integer >= 2"
            )
        if self.calibration_folds < 2:
            raise ValueError(
                f"calibration_folds is {self.calibration_folds}; expected an integer >= 2"
            )
        score_values = None
        if scores is not None:
            score_values = np.asarray(scores, dtype=np.float64)
            if score_values.shape != (data.shape[0],):
                raise ValueError(
                    f"scores has shape {score_values.shape}; "
                    f"expected ({data.shape[0]},), one per gait"
                )
            if not np.isfinite(score_values).all():
                raise ValueError("scores contains non-finite values; expected finite numbers")
        self.scaler_ = fit_minmax(data)
        scaled = self.scaler_.transform(data)
        self.svc_ = self._new_svc().fit(scaled, target)
        self.classes_ = self.svc_.classes_
        self.temperature_ = self._fit_temperature(data, target, int(counts.min()))
        self.regressor_: DominanceRegressor | None = None
        if score_values is not None:
            self.regressor_ = DominanceRegressor(C=self.C, gamma=self.gamma).fit(data, score_values)
        return self

    def _fit_temperature(self, X: NDArray[np.float64], y: NDArray[Any], smallest: int) -> float:
        n_folds = min(int(self.calibration_folds), smallest)
        if n_folds < 2:
            return 1.0
        folds = StratifiedKFold(n_splits=n_folds, shuffle=True, random_state=self.random_state)
        n_classes = self.classes_.size
        out_of_fold = np.empty((X.shape[0], n_classes), dtype=np.float64)
        for train, test in folds.split(X, y):
            scaler = fit_minmax(X[train])
            svc = self._new_svc().fit(scaler.transform(X[train]), y[train])
            out_of_fold[test] = _ovr_scores(svc.decision_function(scaler.transform(X[test])))
        truth = np.searchsorted(self.classes_, y)

        def log_loss(log_t: float) -> float:
            log_p = log_softmax(out_of_fold / np.exp(log_t), axis=1)
            return float(-log_p[np.arange(truth.size), truth].mean())

        best = minimize_scalar(
            log_loss,
            bounds=(np.log(_MIN_TEMPERATURE), np.log(_MAX_TEMPERATURE)),
            method="bounded",
        )
        return float(np.exp(best.x))

    def _scaled(self, X: ArrayLike) -> NDArray[np.float64]:
        check_is_fitted(self)
        data = validate_data(self, X, dtype=np.float64, reset=False)
        scaled: NDArray[np.float64] = self.scaler_.transform(data)
        return scaled

    def extrapolation(self, X: ArrayLike) -> NDArray[np.float64]:
        """|x'| per gait and feature: <= 1 inside the training range, > 1 outside it.

        Returns
        -------
        ndarray, shape (n_gaits, n_features)
            ``|x * scaler_.scale_ + scaler_.min_|``, the scaled value's distance from the middle
            of the training range in half-ranges (``scaling.scaled_extent``).
        """
        check_is_fitted(self)
        data = validate_data(self, X, dtype=np.float64, reset=False)
        return scaled_extent(self.scaler_, data)

    def predict(self, X: ArrayLike) -> NDArray[Any]:
        """The level of each gait: the SVC's prediction on the min-max-scaled features."""
        scaled = self._scaled(X)
        predicted: NDArray[Any] = self.svc_.predict(scaled)
        return predicted

    def decision_function(self, X: ArrayLike) -> NDArray[np.float64]:
        """The SVC's one-versus-rest decision values, shape (n, n_classes); (n,) for two classes."""
        scaled = self._scaled(X)
        decision: NDArray[np.float64] = self.svc_.decision_function(scaled)
        return decision

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
        """softmax(decision_function / temperature_), columns in ``classes_`` order."""
        scores = _ovr_scores(self.decision_function(X))
        proba: NDArray[np.float64] = softmax(scores / self.temperature_, axis=1)
        return proba

    def score_estimate(self, X: ArrayLike) -> NDArray[np.float64]:
        """A continuous dominance estimate r in [-1, 1] per gait (see Notes of the class).

        Raises
        ------
        ValueError
            When ``fit`` got no scores and the classes are not dominance levels.
        """
        check_is_fitted(self)
        if self.regressor_ is not None:
            return self.regressor_.predict(X)
        labels = [str(c) for c in self.classes_.tolist()]
        if set(labels) <= set(LEVELS3):
            centres = LEVEL_CENTRES3
        elif set(labels) <= set(LEVELS5):
            centres = LEVEL_CENTRES5
        else:
            raise ValueError(
                f"score_estimate needs dominance-level classes ({LEVELS5} or {LEVELS3}) or "
                f"fit(..., scores=...); the classes are {labels}"
            )
        weights = np.array([centres[label] for label in labels], dtype=np.float64)
        estimate: NDArray[np.float64] = self.predict_proba(X) @ weights
        return estimate


class DominanceRegressor(RegressorMixin, BaseEstimator):
    """Min-max scaling to [-1, 1], then an RBF SVR of the dominance score, clipped to [-1, 1].

    Parameters
    ----------
    C : float, default=1.0
    gamma : {"scale", "auto"} or float, default="scale"
    epsilon : float, default=0.1
        SVR's insensitive-tube half width, in score units (the score spans 2).

    Attributes
    ----------
    scaler_ : MinMaxScaler
    svr_ : SVR
    n_features_in_ : int

    Notes
    -----
    An addition beside the paper's levels (METHOD.md section 4 classifies only): the same
    features and scaling as the classifier, regressing the normalised score
    r = 2 (s - min s) / (max s - min s) - 1 of METHOD.md section 2. Predictions are clipped to
    [-1, 1], the range r can take.
    """

    def __init__(
        self, *, C: float = 1.0, gamma: str | float = "scale", epsilon: float = 0.1
    ) -> None:
        self.C = C
        self.gamma = gamma
        self.epsilon = epsilon

    def fit(self, X: ArrayLike, y: ArrayLike) -> DominanceRegressor:
        """Fit the scaler and the SVR on scores ``y``; returns self."""
        data: NDArray[np.float64]
        target: NDArray[np.float64]
        data, target = validate_data(self, X, y, dtype=np.float64, y_numeric=True)
        self.scaler_ = fit_minmax(data)
        self.svr_ = SVR(kernel="rbf", C=self.C, gamma=self.gamma, epsilon=self.epsilon).fit(
            self.scaler_.transform(data), target
        )
        return self

    def predict(self, X: ArrayLike) -> NDArray[np.float64]:
        """The estimated score r of each gait, in [-1, 1]."""
        check_is_fitted(self)
        data = validate_data(self, X, dtype=np.float64, reset=False)
        raw = self.svr_.predict(self.scaler_.transform(data))
        clipped: NDArray[np.float64] = np.clip(raw, -1.0, 1.0)
        return clipped
