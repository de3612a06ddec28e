"""Studies, their datasets and stimuli, participants, trials and answers.

Design notes
------------
* ``study.items`` and ``study.attention_checks`` are JSON item definitions, so later study kinds
  (ROADMAP item 2: validation and application studies) can have other items than four 1-5 Likert
  adjectives without a schema change.
* A ``trial`` has a ``kind`` and references its stimulus; a trial showing several gaits later
  gets a link table without touching this one.
* ``stimulus_allocation.n_allocated`` counts the participants (in progress or completed)
  holding the gait in a rating trial. It is maintained by the assignment repository under the
  per-study allocation lock, so allocation reads O(gaits in the study), never O(answers). It
  has a narrow table of its own, beside the stimulus and not in it: an update rewrites the
  whole row, and a stimulus row carries its frames (about 115 KB; on SQLite about 29 overflow
  pages, which a sign-up rewrote for each of its 6-12 gaits, 0.6 ms and 1.4 MB of WAL per
  sign-up; revision 0005), and no index holds the counter (revision 0006).
* ``answer`` rows are immutable once written (an update raises); one answer per trial.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any, Final

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    event,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from service.db.base import Base, UtcDateTime, utcnow

__all__ = [
    "RUNNING_STATUSES",
    "Answer",
    "Dataset",
    "Participant",
    "ParticipantStatus",
    "SessionToken",
    "Stimulus",
    "StimulusAllocation",
    "Study",
    "StudyStatus",
    "Trial",
    "TrialKind",
]


class StudyStatus(StrEnum):
    DRAFT = "draft"
    OPEN = "open"
    PAUSED = "paused"
    CLOSED = "closed"


# A running study: its sessions go on. Open takes new participants; paused only lets those in
# progress finish. Its clips are served, answers and completions taken, sessions resumed.
RUNNING_STATUSES: Final = (StudyStatus.OPEN.value, StudyStatus.PAUSED.value)


class ParticipantStatus(StrEnum):
    IN_PROGRESS = "in_progress"
    COMPLETED = "completed"
    ABANDONED = "abandoned"


class TrialKind(StrEnum):
    RATING = "rating"
    ATTENTION_CHECK = "attention_check"


def _in(values: type[StrEnum]) -> str:
    return ", ".join(f"'{v.value}'" for v in values)


class Study(Base):
    __tablename__ = "study"
    __table_args__ = (
        CheckConstraint(f"status IN ({_in(StudyStatus)})", name="status_allowed"),
        CheckConstraint("abandon_after_s > 0", name="abandon_after_positive"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    slug: Mapped[str] = mapped_column(String(64), unique=True)
    title: Mapped[str] = mapped_column(String(200))
    kind: Mapped[str] = mapped_column(String(32), default="perception")
    description: Mapped[str] = mapped_column(Text, default="")
    status: Mapped[str] = mapped_column(String(16), default=StudyStatus.DRAFT.value)
    consent_text: Mapped[str] = mapped_column(Text, default="")
    instructions_text: Mapped[str] = mapped_column(Text, default="")
    items: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    attention_checks: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    abandon_after_s: Mapped[int] = mapped_column(Integer, default=1800)
    completion_code: Mapped[str] = mapped_column(String(64))
    prolific_completion_url: Mapped[str | None] = mapped_column(String(500), default=None)
    created_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow, onupdate=utcnow)

    datasets: Mapped[list[Dataset]] = relationship(
        back_populates="study", lazy="raise", order_by="Dataset.id"
    )


class Dataset(Base):
    __tablename__ = "dataset"
    __table_args__ = (
        UniqueConstraint("study_id", "name"),
        CheckConstraint("subset_size >= 1", name="subset_size_positive"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    subset_size: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)

    study: Mapped[Study] = relationship(back_populates="datasets", lazy="raise")


class Stimulus(Base):
    __tablename__ = "stimulus"
    __table_args__ = (
        UniqueConstraint("study_id", "gait_id"),
        CheckConstraint("fps > 0", name="fps_positive"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    dataset_id: Mapped[int] = mapped_column(
        ForeignKey("dataset.id", ondelete="CASCADE"), index=True
    )
    gait_id: Mapped[str] = mapped_column(String(200))
    fps: Mapped[float] = mapped_column(Float)
    n_frames: Mapped[int] = mapped_column(Integer)
    # The (T, 16, 3) float64 joint array as .npy bytes (numpy.save), metres, y up.
    frames: Mapped[bytes] = mapped_column(LargeBinary)
    source: Mapped[str] = mapped_column(String(500), default="")
    meta: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)


class StimulusAllocation(Base):
    """A stimulus' allocation counter (module docstring), one row per stimulus.

    ``study_id`` and ``dataset_id`` repeat the stimulus' (which never change; the row goes with
    its stimulus), so that a sign-up reads a study's counters from this table alone, through
    the index on ``study_id``.

    No index holds ``n_allocated``, so that PostgreSQL updates a counter in place on its page
    (a heap-only tuple: no new entry in any index), given free room there (the fillfactor: the
    table's pages are filled only half). Every sign-up raises 6-12 counters. With
    ``n_allocated`` in a covering index, each raise added an entry to both indexes, and the
    study's index range filled with dead entries that every sign-up's read walked (1,529 of them
    for 179 live rows after 150 sign-ups; revision 0006).
    """

    __tablename__ = "stimulus_allocation"
    __table_args__ = (
        CheckConstraint("n_allocated >= 0", name="n_allocated_nonnegative"),
        Index("ix_stimulus_allocation_study_id", "study_id"),
        {"postgresql_with": {"fillfactor": 50}},
    )

    stimulus_id: Mapped[int] = mapped_column(
        ForeignKey("stimulus.id", ondelete="CASCADE"), primary_key=True
    )
    study_id: Mapped[int] = mapped_column(Integer)
    dataset_id: Mapped[int] = mapped_column(Integer)
    n_allocated: Mapped[int] = mapped_column(Integer, default=0)


class Participant(Base):
    __tablename__ = "participant"
    __table_args__ = (
        UniqueConstraint("study_id", "platform", "worker_id"),
        CheckConstraint(f"status IN ({_in(ParticipantStatus)})", name="status_allowed"),
        CheckConstraint("platform IN ('mturk', 'prolific', 'direct')", name="platform_allowed"),
        # The abandonment sweep reads only the in-progress sessions of one study, oldest first.
        # Led by the status: only the unique index leads with the study, so that a probe of a
        # worker's session by its key cannot be planned on this one (migration 0007).
        Index("ix_participant_status_study_id_last_active_at", "status", "study_id",
              "last_active_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    # Indexed by the unique constraint above (study_id leads it).
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"))
    dataset_id: Mapped[int] = mapped_column(
        ForeignKey("dataset.id", ondelete="NO ACTION"), index=True
    )
    platform: Mapped[str] = mapped_column(String(16))
    worker_id: Mapped[str] = mapped_column(String(200))
    assignment_id: Mapped[str | None] = mapped_column(String(200), default=None)
    hit_id: Mapped[str | None] = mapped_column(String(200), default=None)
    turk_submit_to: Mapped[str | None] = mapped_column(String(500), default=None)
    prolific_study_id: Mapped[str | None] = mapped_column(String(200), default=None)
    prolific_session_id: Mapped[str | None] = mapped_column(String(200), default=None)
    status: Mapped[str] = mapped_column(String(16), default=ParticipantStatus.IN_PROGRESS.value)
    demographics: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    user_agent: Mapped[str | None] = mapped_column(String(500), default=None)
    started_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)
    last_active_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)
    completed_at: Mapped[datetime | None] = mapped_column(UtcDateTime, default=None)
    abandoned_at: Mapped[datetime | None] = mapped_column(UtcDateTime, default=None)

    trials: Mapped[list[Trial]] = relationship(
        back_populates="participant", lazy="raise", order_by="Trial.position"
    )


class SessionToken(Base):
    """A bearer token of a participant's session, kept only as its SHA-256 hex digest.

    A worker who signs up again while in progress gets a new token; the newest few keep working
    (other tabs or devices of the same worker), older ones are revoked (service.studies.sessions).
    """

    __tablename__ = "session_token"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    participant_id: Mapped[int] = mapped_column(
        ForeignKey("participant.id", ondelete="CASCADE"), index=True
    )
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)


class Trial(Base):
    __tablename__ = "trial"
    __table_args__ = (
        UniqueConstraint("participant_id", "position"),
        CheckConstraint(f"kind IN ({_in(TrialKind)})", name="kind_allowed"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    # Indexed by the unique (participant_id, position) above, which it leads.
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id", ondelete="CASCADE"))
    position: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(32), default=TrialKind.RATING.value)
    stimulus_id: Mapped[int] = mapped_column(
        ForeignKey("stimulus.id", ondelete="NO ACTION"), index=True
    )
    attention_instruction: Mapped[str | None] = mapped_column(Text, default=None)
    attention_expected: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)

    participant: Mapped[Participant] = relationship(back_populates="trials", lazy="raise")
    stimulus: Mapped[Stimulus] = relationship(lazy="raise")
    answer: Mapped[Answer | None] = relationship(
        back_populates="trial", lazy="raise", uselist=False
    )


class Answer(Base):
    __tablename__ = "answer"
    __table_args__ = (
        CheckConstraint("watched_ms >= 0", name="watched_ms_nonnegative"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    trial_id: Mapped[int] = mapped_column(
        ForeignKey("trial.id", ondelete="CASCADE"), unique=True
    )
    participant_id: Mapped[int] = mapped_column(
        ForeignKey("participant.id", ondelete="CASCADE"), index=True
    )
    ratings: Mapped[dict[str, Any]] = mapped_column(JSON)
    watched_ms: Mapped[int] = mapped_column(Integer)
    dropped_frames: Mapped[int | None] = mapped_column(Integer, default=None)
    client_shown_at: Mapped[datetime | None] = mapped_column(UtcDateTime, default=None)
    client_answered_at: Mapped[datetime | None] = mapped_column(UtcDateTime, default=None)
    attention_passed: Mapped[bool | None] = mapped_column(Boolean, default=None)
    received_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)

    trial: Mapped[Trial] = relationship(back_populates="answer", lazy="raise")


@event.listens_for(Answer, "before_update")
def _answers_are_immutable(_mapper: Any, _connection: Any, target: Answer) -> None:
    raise ValueError(
        f"answer {target.id} for trial {target.trial_id} was about to be updated; "
        "answers are immutable once stored"
    )
