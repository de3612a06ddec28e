"""Background jobs, analysis runs with their per-gait labels, cached features and model versions.

Design notes
------------
* A ``job`` row is the durable record of background work (huey's queue alone loses a task whose
  worker dies mid-run). A worker claims a job with one conditional UPDATE (queued, or running
  with a stale heartbeat), beats ``heartbeat_at`` while it works and writes ``progress``; the
  reaper re-queues running jobs whose heartbeat went stale. The task is keyed by the job id, so
  running it twice is harmless.
* ``analysis_run`` is one perception analysis of a study (parameters and the full result JSON);
  its ``gait_label`` rows are the labels it gave each stimulus. A model version names the run
  its training labels came from (``label_source_run_id``).
* ``stimulus_feature`` caches the 29 features of a stimulus per feature version, so retraining
  does not recompute them and a new feature version never mixes with an old one.
* ``model_version`` keeps the fitted estimator (pickled bytes with their SHA-256), its metrics,
  the training set and the versions it was built from. ``job_id`` is unique: a job that is
  re-run after its model was stored finds it instead of training again.
* ``active_model`` is a single-row pointer (``slot = 'default'``): activation is one UPDATE of
  that row, so exactly one version is active and switching is atomic; every app process reads
  this row to notice a new model without a restart.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    JSON,
    CheckConstraint,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column

from service.db.base import Base, UtcDateTime, utcnow

__all__ = [
    "DEFAULT_SLOT",
    "ActiveModel",
    "AnalysisRun",
    "GaitLabel",
    "Job",
    "JobStatus",
    "ModelVersion",
    "StimulusFeature",
]

DEFAULT_SLOT = "default"


class JobStatus(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


class Job(Base):
    __tablename__ = "job"
    __table_args__ = (
        CheckConstraint(
            "status IN ('queued', 'running', 'succeeded', 'failed')", name="status_allowed"
        ),
        CheckConstraint("progress >= 0 AND progress <= 1", name="progress_in_unit_range"),
        CheckConstraint("attempts >= 0 AND max_attempts >= 1", name="attempts_valid"),
        # The reaper reads running jobs by heartbeat.
        Index("ix_job_status_heartbeat_at", "status", "heartbeat_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(32))
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default=JobStatus.QUEUED.value)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    message: Mapped[str] = mapped_column(Text, default="")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    error: Mapped[str | None] = mapped_column(Text, default=None)
    requested_by_id: Mapped[int | None] = mapped_column(
        ForeignKey("user.id", ondelete="SET NULL"), index=True, default=None
    )
    created_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UtcDateTime, default=None)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UtcDateTime, default=None)
    finished_at: Mapped[datetime | None] = mapped_column(UtcDateTime, default=None)


class AnalysisRun(Base):
    __tablename__ = "analysis_run"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("job.id", ondelete="SET NULL"), index=True, default=None
    )
    # splits, seed, weights: what the analysis was asked for
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    # AnalysisResult.to_json(): the INTERFACES.md analyze object
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    n_gaits: Mapped[int] = mapped_column(Integer)
    n_participants: Mapped[int] = mapped_column(Integer)
    n_ratings: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)


class GaitLabel(Base):
    __tablename__ = "gait_label"
    __table_args__ = (
        UniqueConstraint("analysis_run_id", "stimulus_id"),
        CheckConstraint("level5 IN ('HS', 'S', 'N', 'D', 'HD')", name="level5_allowed"),
        CheckConstraint("level3 IN ('S', 'N', 'D')", name="level3_allowed"),
        CheckConstraint("r >= -1 AND r <= 1", name="r_in_range"),
        # Algorithm 1 reads the gaits of one level of one run.
        Index("ix_gait_label_analysis_run_id_level5", "analysis_run_id", "level5"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    # Indexed by the unique constraint and the composite index (analysis_run_id leads both).
    analysis_run_id: Mapped[int] = mapped_column(
        ForeignKey("analysis_run.id", ondelete="CASCADE")
    )
    stimulus_id: Mapped[int] = mapped_column(
        ForeignKey("stimulus.id", ondelete="CASCADE"), index=True
    )
    n_raters: Mapped[int] = mapped_column(Integer)
    mean_submissive: Mapped[float] = mapped_column(Float)
    mean_withdrawn: Mapped[float] = mapped_column(Float)
    mean_dominant: Mapped[float] = mapped_column(Float)
    mean_confident: Mapped[float] = mapped_column(Float)
    score: Mapped[float] = mapped_column(Float)
    r: Mapped[float] = mapped_column(Float)
    level5: Mapped[str] = mapped_column(String(2))
    level3: Mapped[str] = mapped_column(String(1))


class StimulusFeature(Base):
    __tablename__ = "stimulus_feature"
    __table_args__ = (UniqueConstraint("stimulus_id", "feature_version"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    # Indexed by the unique constraint (stimulus_id leads it).
    stimulus_id: Mapped[int] = mapped_column(ForeignKey("stimulus.id", ondelete="CASCADE"))
    feature_version: Mapped[str] = mapped_column(String(64))
    # FEATURE_NAMES order; JSON floats round-trip float64 exactly.
    values: Mapped[list[float]] = mapped_column(JSON)
    computed_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)


class ModelVersion(Base):
    __tablename__ = "model_version"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int | None] = mapped_column(
        ForeignKey("study.id", ondelete="SET NULL"), index=True, default=None
    )
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("job.id", ondelete="SET NULL"), unique=True, default=None
    )
    label_source_run_id: Mapped[int | None] = mapped_column(
        ForeignKey("analysis_run.id", ondelete="SET NULL"), index=True, default=None
    )
    # pickle of the fitted service.core.classifier estimators; checked against the digest on load
    artifact: Mapped[bytes] = mapped_column(LargeBinary)
    artifact_sha256: Mapped[str] = mapped_column(String(64))
    feature_version: Mapped[str] = mapped_column(String(64))
    feature_names: Mapped[list[str]] = mapped_column(JSON)
    training_gait_ids: Mapped[list[str]] = mapped_column(JSON)
    n_train: Mapped[int] = mapped_column(Integer)
    accuracy3: Mapped[float | None] = mapped_column(Float, default=None)
    accuracy5: Mapped[float | None] = mapped_column(Float, default=None)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON)
    trained_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)


class ActiveModel(Base):
    __tablename__ = "active_model"

    slot: Mapped[str] = mapped_column(String(32), primary_key=True)
    model_version_id: Mapped[int] = mapped_column(
        ForeignKey("model_version.id", ondelete="RESTRICT"), index=True
    )
    activated_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)
