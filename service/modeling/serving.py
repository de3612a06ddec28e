"""The served model: load a model version's artifact, classify gaits, follow activations.

``ActiveModelCache`` is what every app process (and ``demeanor classify``) holds: it reads the
active-model pointer (one primary-key lookup) at most every ``refresh_s`` seconds and, when the
id changed, loads the new artifact. So a training in one process, or a worker, is picked up by
every other process without a restart, at the cost of one tiny query per interval.
"""

from __future__ import annotations

import functools
import hashlib
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session, sessionmaker

from service.core.classifier.extrapolation import EXTRAPOLATION_LIMIT, range_warnings
from service.core.classifier.labels import LEVEL3_OF_LEVEL5, LEVELS5
from service.core.classifier.scaling import scaled_extent
from service.core.classifier.serialization import ModelFormatError, from_bytes, to_bytes
from service.core.gait import Gait
from service.core.gait.features import FEATURE_NAMES, FEATURE_VERSION, compute_features_many
from service.db.engine import session_scope
from service.db.models.ml import ModelVersion
from service.db.repositories import models as model_rows
from service.errors import ServiceUnavailable, Unprocessable
from service.modeling.compiled import CompiledModel, compile_model
from service.modeling.gait_minimum import CLASSIFY_MINIMUM
from service.modeling.svm_kernel import SvmOutputs
from service.modeling.warmup import warm_up

__all__ = [
    "ARTIFACT_FORMAT",
    "NO_MODEL_DETAIL",
    "ActiveModelCache",
    "LoadedModel",
    "dump_artifact",
    "load_model_version",
]

ARTIFACT_FORMAT = 1
NO_MODEL_DETAIL = "no classifier has been trained yet"


def dump_artifact(*, level5: Any, level3: Any, feature_names: list[str]) -> tuple[bytes, str]:
    """The fitted pair as bytes (``service.core.classifier.serialization``: a JSON header with
    the feature, scikit-learn and numpy versions, then the pickle) and their SHA-256 digest."""
    blob = to_bytes(
        {"level5": level5, "level3": level3},
        feature_names=feature_names,
        feature_version=FEATURE_VERSION,
        metadata={"artifact_format": ARTIFACT_FORMAT},
    )
    return blob, hashlib.sha256(blob).hexdigest()


@dataclass(frozen=True, eq=False)
class LoadedModel:
    """A model version ready to classify: the two fitted estimators and what describes them."""

    version_id: int
    trained_at: datetime
    accuracy3: float | None
    accuracy5: float | None
    feature_version: str
    level5: Any
    level3: Any
    # The same estimators evaluated in numpy (None: call the estimators; see ``compiled``).
    compiled: CompiledModel | None = None

    def info(self) -> dict[str, Any]:
        """The ``model`` object of the /classify answer (a fresh copy: callers may add to it)."""
        return dict(self._info)

    @functools.cached_property
    def _info(self) -> dict[str, Any]:
        return {
            "id": self.version_id,
            "trained_at": self.trained_at.isoformat(),
            "accuracy3": self.accuracy3,
            "accuracy5": self.accuracy5,
            "feature_version": self.feature_version,
        }

    def classify_features(self, features: NDArray[np.float64]) -> list[dict[str, Any]]:
        """Answers for a (N, 29) feature matrix, one dict per row (without the model info).

        ``level`` is the five-level SVM's decision, ``probabilities`` its calibrated class
        probabilities for all five levels (0 for a level absent from the training labels),
        ``level3`` the three-level SVM's decision (trained on the three-level labels, as the
        paper evaluates it) and ``score`` the continuous dominance estimate in [-1, 1].
        ``warnings`` names each feature far outside the training range (``range_warnings``).
        """
        features = np.atleast_2d(features)
        if not np.isfinite(features).all():
            row, column = np.argwhere(~np.isfinite(features))[0]
            raise Unprocessable(
                f"feature {FEATURE_NAMES[column]} of gait {row} is not finite; expected a walk "
                "with joint positions in metres"
            )
        return self._answers(features)

    def _answers(self, features: NDArray[np.float64]) -> list[dict[str, Any]]:
        """``classify_features`` of a (N, 29) matrix already known to be finite."""
        kernel = self.compiled.kernel if self.compiled is not None else None
        if kernel is not None:
            return self._answers_from_kernel(features, kernel.evaluate(features, reuse=True))
        if self.compiled is not None:
            levels, proba, raw_scores, levels3 = self.compiled.evaluate(features)
        else:
            levels = self.level5.predict(features)
            proba = self.level5.predict_proba(features)
            levels3 = self.level3.predict(features) if self.level3 is not None else None
            raw_scores = self.level5.score_estimate(features)
        scores = np.clip(raw_scores, -1.0, 1.0)
        classes = [str(c) for c in self.level5.classes_]
        column = {c: k for k, c in enumerate(classes)}
        answers = []
        for i, level in enumerate(levels):
            level = str(level)
            answers.append(
                {
                    "level": level,
                    "level3": str(levels3[i]) if levels3 is not None else LEVEL3_OF_LEVEL5[level],
                    "probabilities": {
                        name: float(proba[i, column[name]]) if name in column else 0.0
                        for name in LEVELS5
                    },
                    "score": float(scores[i]),
                    "warnings": [],
                }
            )
        self._add_range_warnings(features, answers)
        return answers

    @functools.cached_property
    def _labels(self) -> tuple[list[str], list[str] | None, list[tuple[str, int]]]:
        """(five-level class names, three-level class names, (level, probability column or -1)
        for each of LEVELS5): what every answer built from the kernel's indices needs."""
        classes5 = [str(c) for c in self.level5.classes_]
        classes3 = [str(c) for c in self.level3.classes_] if self.level3 is not None else None
        columns = [(name, classes5.index(name) if name in classes5 else -1) for name in LEVELS5]
        return classes5, classes3, columns

    def _answers_from_kernel(
        self, features: NDArray[np.float64], out: SvmOutputs
    ) -> list[dict[str, Any]]:
        """``classify_features``'s answers from the compiled SVMs' index arrays."""
        classes5, classes3, columns = self._labels
        answers = []
        for level_index, level3_index, proba, score in zip(
            out.level5.tolist(),
            out.level3.tolist(),
            out.proba.tolist(),
            out.score.tolist(),
            strict=True,
        ):
            level = classes5[level_index]
            answers.append(
                {
                    "level": level,
                    "level3": classes3[level3_index]
                    if classes3 is not None
                    else LEVEL3_OF_LEVEL5[level],
                    "probabilities": {
                        name: proba[column] if column >= 0 else 0.0 for name, column in columns
                    },
                    "score": score,
                    "warnings": [],
                }
            )
        # The kernel measured each gait's largest |x'|: only the rare flagged gaits are worded.
        flagged = [row for row, x in enumerate(out.extent.tolist()) if x > EXTRAPOLATION_LIMIT]
        if flagged:
            worded = range_warnings(self.level5, features[flagged], FEATURE_NAMES)
            for row, lines in zip(flagged, worded, strict=True):
                answers[row]["warnings"] = lines
        return answers

    def _add_range_warnings(
        self, features: NDArray[np.float64], answers: list[dict[str, Any]]
    ) -> None:
        """Policy for a gait outside the training range (paper mode, no clipping): it is still
        classified, and each feature whose scaled value lies beyond +-EXTRAPOLATION_LIMIT (a
        quarter of the range past its nearer end) is named in the answer's ``warnings``, the
        farthest first: far outside, the RBF kernel fades and the answer rests on the SVMs'
        intercepts. Both SVMs share the training features, so the five-level one's range is
        the range."""
        # One vectorised pass decides; only the rare flagged gaits are worded.
        extent = scaled_extent(self.level5.scaler_, features)
        flagged = np.flatnonzero((extent > EXTRAPOLATION_LIMIT).any(axis=1))
        if flagged.size == 0:
            return
        worded = range_warnings(self.level5, features[flagged], FEATURE_NAMES)
        for row, lines in zip(flagged.tolist(), worded, strict=True):
            answers[row]["warnings"] = lines

    def classify(self, gaits: list[Gait]) -> list[dict[str, Any]]:
        """Full /classify answers (with ``model``) for each gait, in order.

        Raises
        ------
        Unprocessable
            When a gait is shorter than ``CLASSIFY_MINIMUM`` (its features would not all be
            measured), or its features are not finite (coordinates so large that speeds or
            accelerations overflow): such a gait is not a walk in metres.
        """
        for row, gait in enumerate(gaits):
            CLASSIFY_MINIMUM.check(
                gait.n_frames, gait.fps, what=f"gait {row}" if len(gaits) > 1 else "the gait"
            )
        info = self.info()
        # Overflow is reported below as a client error, not as warnings in the server log.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            features = compute_features_many(gaits)
        finite = np.isfinite(features)
        if not finite.all():
            row, column = np.argwhere(~finite)[0]
            extent = float(np.abs(gaits[row].frames).max())
            prefix = f"gait {row}: " if len(gaits) > 1 else ""
            raise Unprocessable(
                f"{prefix}feature {FEATURE_NAMES[column]} is not finite (coordinates reach "
                f"{extent:.3g}); expected a walk with joint positions in metres"
            )
        answers = self._answers(features)
        for answer in answers:
            answer["model"] = info
        return answers


def load_model_version(version: ModelVersion) -> LoadedModel:
    """Unpickle a version's artifact after checking its digest and feature version.

    The artifact comes from this application's own database (trusted storage); the digest
    guards against a truncated or mismatched blob, not against a hostile database.
    """
    digest = hashlib.sha256(version.artifact).hexdigest()
    if digest != version.artifact_sha256:
        raise ServiceUnavailable(
            f"model version {version.id} is damaged: its artifact digest {digest[:12]}... "
            f"does not match the stored {version.artifact_sha256[:12]}...; train again"
        )
    if version.feature_version != FEATURE_VERSION:
        raise ServiceUnavailable(
            f"model version {version.id} was trained on feature version "
            f"{version.feature_version!r}, this server computes {FEATURE_VERSION!r}; train again"
        )
    try:
        # Unpickles: trusted, these bytes were written by this application into its database.
        loaded = from_bytes(version.artifact, expected_feature_version=FEATURE_VERSION)
    except ModelFormatError as exc:
        raise ServiceUnavailable(f"model version {version.id} cannot be served: {exc}") from exc
    payload = loaded.model
    if not isinstance(payload, dict) or set(payload) != {"level5", "level3"}:
        raise ServiceUnavailable(
            f"model version {version.id} holds {loaded.header.estimator}, not the five- and "
            "three-level classifiers; train again"
        )
    # The kernels a request runs, loaded here rather than by the first request (a no-op once
    # the app's start-up warm-up has done it).
    warm_up()
    return LoadedModel(
        version_id=version.id,
        trained_at=version.trained_at,
        accuracy3=version.accuracy3,
        accuracy5=version.accuracy5,
        feature_version=version.feature_version,
        level5=payload["level5"],
        level3=payload["level3"],
        compiled=compile_model(payload["level5"], payload["level3"]),
    )


class ActiveModelCache:
    """The active model of one database, refreshed at most every ``refresh_s`` seconds.

    Thread-safe: concurrent requests share one loaded model; a reload happens once.
    """

    def __init__(self, factory: sessionmaker[Session], *, refresh_s: float = 1.0) -> None:
        if refresh_s < 0:
            raise ValueError(f"refresh_s is {refresh_s!r}; expected a number >= 0")
        self._factory = factory
        self._refresh_s = refresh_s
        self._lock = threading.Lock()
        self._model: LoadedModel | None = None
        self._checked_at = -float("inf")

    def cached(self) -> LoadedModel | None:
        """The model if it is loaded and checked within ``refresh_s``, else None (no I/O)."""
        model = self._model
        if model is not None and time.monotonic() - self._checked_at < self._refresh_s:
            return model
        return None

    def get(self) -> LoadedModel:
        """The active model; ``ServiceUnavailable`` (503) when none has been trained."""
        now = time.monotonic()
        model = self.cached()
        if model is not None:
            return model
        with self._lock:
            if self._model is not None and now - self._checked_at < self._refresh_s:
                return self._model
            with session_scope(self._factory, write=False) as session:
                active_id = model_rows.active_model_version_id(session)
                if active_id is None:
                    self._model = None
                elif self._model is None or self._model.version_id != active_id:
                    self._model = load_model_version(
                        model_rows.get_model_version(session, active_id)
                    )
            self._checked_at = time.monotonic()
            if self._model is None:
                raise ServiceUnavailable(NO_MODEL_DETAIL)
            return self._model
