"""The training use case: ratings -> analysis -> labels -> features -> classifier -> new model.

``run_training`` reads a study's responses, runs the perception analysis (METHOD.md section 2),
labels each gait, computes (or reads cached) features (section 3), fits the five- and
three-level classifiers (section 4), evaluates them with the paper's repeated 10-fold protocol
(and the cross-dataset table when the study has several datasets), then stores the analysis
run, its labels and the new model version and activates it, all in one transaction: a crash
before that commit leaves nothing behind, a crash after it is found by the job id on re-run.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.core.analysis import analyze, ratings_from_rows
from service.core.classifier import DominanceClassifier
from service.core.classifier.cross_dataset import cross_dataset_table
from service.core.gait.features import FEATURE_NAMES, FEATURE_VERSION
from service.db.engine import session_scope
from service.db.repositories import labels as label_rows
from service.db.repositories import models as model_rows
from service.db.repositories.exports import iter_response_rows
from service.jobs.runner import ProgressFn
from service.modeling.features import stimulus_features
from service.modeling.options import DEFAULT_REPEATS, TrainingOptions
from service.modeling.serving import dump_artifact

__all__ = [
    "DEFAULT_REPEATS",
    "TrainingOptions",
    "TrainingReport",
    "run_training",
    "train_job_handler",
]

@dataclass(frozen=True)
class TrainingReport:
    model_version_id: int
    analysis_run_id: int | None
    n_train: int
    accuracy3: float | None
    accuracy5: float | None
    reused: bool = False

    def to_json(self) -> dict[str, Any]:
        return {
            "model_version_id": self.model_version_id,
            "analysis_run_id": self.analysis_run_id,
            "n_train": self.n_train,
            "accuracy3": self.accuracy3,
            "accuracy5": self.accuracy5,
            "reused": self.reused,
        }


def _noop(fraction: float, message: str | None = None) -> None:
    del fraction, message


_NO_PROGRESS: ProgressFn = _noop


def _existing(factory: sessionmaker[Session], job_id: int | None) -> TrainingReport | None:
    if job_id is None:
        return None
    with session_scope(factory, write=False) as session:
        version = model_rows.model_version_for_job(session, job_id)
        if version is None:
            return None
        return TrainingReport(
            model_version_id=version.id,
            analysis_run_id=version.label_source_run_id,
            n_train=version.n_train,
            accuracy3=version.accuracy3,
            accuracy5=version.accuracy5,
            reused=True,
        )


def _stage(progress: ProgressFn, start: float, end: float, message: str) -> Callable[[float], None]:
    """A progress callback mapping a stage's own 0..1 onto [start, end] of the whole job."""
    progress(start, message)

    def report(fraction: float) -> None:
        progress(start + (end - start) * min(max(fraction, 0.0), 1.0))

    return report


def run_training(
    factory: sessionmaker[Session],
    study_slug: str,
    *,
    options: TrainingOptions | None = None,
    progress: ProgressFn | None = None,
    job_id: int | None = None,
) -> TrainingReport:
    """Train, evaluate, store and activate a new model version from a study's ratings.

    Raises
    ------
    NotFound
        The study does not exist.
    ValueError
        (``AnalysisError``, ``RatingsError`` among them) when the ratings cannot support the
        analysis or the classifier (for example a single dominance level among the gaits).
    """
    options = options or TrainingOptions()
    report: ProgressFn = progress if progress is not None else _NO_PROGRESS
    existing = _existing(factory, job_id)
    if existing is not None:
        return existing

    report(0.0, f"reading the responses of study {study_slug!r}")
    with session_scope(factory, write=False) as session:
        study = label_rows.study_by_slug(session, study_slug)
        study_id = study.id
        # Streamed into the columnar table: the rows themselves are never all in memory.
        ratings = ratings_from_rows(
            iter_response_rows(session, study_slug), source=f"study {study_slug!r}"
        )
        stimuli = label_rows.study_stimuli(session, study_id)
    if ratings.n_answers == 0:
        raise ValueError(
            f"study {study_slug!r} has no answers yet; collect ratings before training"
        )

    report(0.02, "analysing the ratings")
    by_gait = {s.gait_id: s for s in stimuli}
    analysis = analyze(
        ratings,
        splits=options.analysis_splits,
        seed=options.seed,
        weights="paper" if options.weights == "paper" else "pca",
        # Every gait the study shows, so that one nobody rated is listed (warnings and
        # excluded_gaits of the stored run) instead of silently missing from the labels.
        expected_gaits={s.gait_id: s.dataset for s in stimuli},
    )
    analysis_json = analysis.to_json()
    labelled = [g for g in analysis.gaits if g.gait_id in by_gait]
    if len(labelled) < 2:
        raise ValueError(
            f"study {study_slug!r} has {len(labelled)} labelled gait(s); training needs at least 2"
        )
    train_stimuli = [by_gait[g.gait_id] for g in labelled]

    features = stimulus_features(
        factory, train_stimuli, progress=_stage(report, 0.05, 0.15, "computing gait features")
    )
    y5 = np.array([g.level5 for g in labelled])
    y3 = np.array([g.level3 for g in labelled])
    r = np.array([g.r for g in labelled], dtype=np.float64)
    datasets = [g.dataset for g in labelled]
    for name, y in (("five", y5), ("three", y3)):
        if np.unique(y).size < 2:
            raise ValueError(
                f"every labelled gait of study {study_slug!r} has the same {name}-level label "
                f"({y[0]!r}); the classifier needs at least two levels"
            )

    report(0.15, "fitting the classifiers")
    model5 = DominanceClassifier(random_state=options.seed).fit(features, y5, scores=r)
    model3 = DominanceClassifier(random_state=options.seed).fit(features, y3, scores=r)

    n_datasets = len(set(datasets))
    # The table's first row trains and tests on every gait ("All", or the one dataset): it is
    # the paper's headline 10-fold protocol, so the model's accuracies are read from it rather
    # than cross-validating the same gaits twice.
    table = cross_dataset_table(
        features,
        y5,
        datasets,
        n_splits=options.n_splits,
        n_repeats=options.repeats,
        random_state=options.seed,
        progress=_progress_of_repeats(
            _stage(
                report,
                0.18,
                0.97,
                f"cross-validating (10 folds x {options.repeats} repeats"
                + (f", {n_datasets} datasets" if n_datasets > 1 else "")
                + ")",
            )
        ),
    )
    overall = table.rows[0]
    accuracy5, accuracy3 = overall.levels5.accuracy, overall.levels3.accuracy

    metrics: dict[str, Any] = {
        "protocol": options.to_json(),
        "cv5": overall.levels5.to_json(),
        "cv3": overall.levels3.to_json(),
        "cross_dataset": table.to_json() if n_datasets > 1 else None,
        "cross_dataset_markdown": table.to_markdown() if n_datasets > 1 else None,
        "datasets": dict(sorted(Counter(datasets).items())),
        "label_distribution5": {k: int(v) for k, v in sorted(Counter(y5.tolist()).items())},
        "label_distribution3": {k: int(v) for k, v in sorted(Counter(y3.tolist()).items())},
        "analysis": {
            "n_gaits": analysis.n_gaits,
            "n_participants": analysis.n_participants,
            "n_ratings": analysis.n_ratings,
            "split_half": analysis_json.get("split_half"),
            "pca": analysis_json.get("pca"),
            "warnings": list(analysis.warnings),
        },
        "score_estimate": "SVR on the normalised dominance score r (DominanceRegressor)",
        "probabilities": "softmax of the one-versus-rest decision values, temperature-calibrated",
    }
    artifact, digest = dump_artifact(
        level5=model5, level3=model3, feature_names=list(FEATURE_NAMES)
    )

    report(0.97, "storing and activating the new model")
    with session_scope(factory) as session:
        if job_id is not None and model_rows.model_version_for_job(session, job_id) is not None:
            raced = True  # another worker of the same job stored it first
        else:
            raced = False
            run = label_rows.add_analysis_run(
                session,
                study_id=study_id,
                job_id=job_id,
                params={
                    "splits": options.analysis_splits,
                    "seed": options.seed,
                    "weights": options.weights,
                },
                result=analysis_json,
            )
            label_rows.add_gait_labels(
                session, run.id, [(by_gait[g.gait_id].id, g.to_json()) for g in labelled]
            )
            version = model_rows.add_model_version(
                session,
                study_id=study_id,
                job_id=job_id,
                label_source_run_id=run.id,
                artifact=artifact,
                artifact_sha256=digest,
                feature_version=FEATURE_VERSION,
                feature_names=list(FEATURE_NAMES),
                training_gait_ids=[g.gait_id for g in labelled],
                n_train=len(labelled),
                accuracy3=accuracy3,
                accuracy5=accuracy5,
                metrics=metrics,
            )
            model_rows.activate_model_version(session, version.id)
            result = TrainingReport(
                model_version_id=version.id,
                analysis_run_id=run.id,
                n_train=len(labelled),
                accuracy3=accuracy3,
                accuracy5=accuracy5,
            )
    if raced:
        found = _existing(factory, job_id)
        if found is None:  # pragma: no cover - the row was seen inside the transaction
            raise RuntimeError(f"the model version of job {job_id} vanished")
        return found
    report(1.0, f"model version {result.model_version_id} is active")
    return result


def _progress_of_repeats(stage: Callable[[float], None]) -> Callable[[int, int], None]:
    def on_repeat(done: int, total: int) -> None:
        stage(done / total if total else 1.0)

    return on_repeat


def train_job_handler(
    factory: sessionmaker[Session],
    job_id: int,
    params: Mapping[str, Any],
    progress: ProgressFn,
) -> dict[str, Any]:
    """The ``train`` job: ``params`` = {"study": slug, "repeats": R, ...TrainingOptions}."""
    study = params.get("study")
    if not isinstance(study, str) or not study:
        raise ValueError(f"a train job needs a study slug in params; received {study!r}")
    report = run_training(
        factory,
        study,
        options=TrainingOptions.from_params(params),
        progress=progress,
        job_id=job_id,
    )
    return report.to_json()
