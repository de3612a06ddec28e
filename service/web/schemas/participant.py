"""Request and response bodies of the participant API (INTERFACES.md)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal
from urllib.parse import urlsplit

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, StrictInt, field_validator

from service.web.schemas.text import PrintableText

__all__ = [
    "AnswerAck",
    "AnswerBody",
    "CompletionOut",
    "DemographicsBody",
    "SessionCreate",
    "SessionOut",
    "SessionStateOut",
    "TrialOut",
]

# Where MTurk may send a worker back to; anything else would make us an open redirect.
MTURK_SUBMIT_HOSTS = ("www.mturk.com", "workersandbox.mturk.com")

Id = Annotated[PrintableText, Field(min_length=1, max_length=200)]


class SessionCreate(BaseModel):
    """Sign-up: the platform and the ids it put in the study URL."""

    model_config = ConfigDict(extra="forbid")

    platform: Literal["mturk", "prolific", "direct"] = "direct"
    worker_id: Id | None = Field(
        default=None,
        description="MTurk workerId or Prolific PROLIFIC_PID; optional for direct visitors",
    )
    assignment_id: Id | None = None
    hit_id: Id | None = None
    turk_submit_to: Annotated[PrintableText, Field(max_length=500)] | None = None
    prolific_study_id: Id | None = None
    prolific_session_id: Id | None = None

    @field_validator("turk_submit_to")
    @classmethod
    def _mturk_host(cls, value: str | None) -> str | None:
        if value is None:
            return None
        parts = urlsplit(value)
        if parts.scheme != "https" or parts.hostname not in MTURK_SUBMIT_HOSTS:
            raise ValueError(
                f"turk_submit_to is {value!r}; allowed: https://{MTURK_SUBMIT_HOSTS[0]} or "
                f"https://{MTURK_SUBMIT_HOSTS[1]}"
            )
        return f"https://{parts.hostname}"


class TrialOut(BaseModel):
    id: int
    position: int
    kind: Literal["rating", "attention_check"]
    stimulus_id: int = Field(description="The clip's id, as in the session's stimuli bundle")
    stimulus_url: str
    items: list[dict[str, Any]]
    instruction: str | None = Field(description="The attention check's instruction, else null")
    answered: bool
    answer: dict[str, int] | None


class CompletionOut(BaseModel):
    completion_code: str
    redirect_url: str | None


class SessionStateOut(BaseModel):
    status: Literal["in_progress", "completed", "abandoned"]
    resumed: bool
    study: dict[str, Any]
    dataset: str
    trials: list[TrialOut]
    next_trial_index: int | None = Field(description="First unanswered trial; null when done")
    completion: CompletionOut | None = None
    demographics: dict[str, Any] | None = None


class SessionOut(SessionStateOut):
    token: str = Field(description="Bearer of this session; keep it to resume (256 bits)")


class AnswerBody(BaseModel):
    """One trial's answer. Ratings are checked against the study's items (names and scale)."""

    model_config = ConfigDict(extra="forbid")

    ratings: dict[Annotated[PrintableText, Field(max_length=64)], StrictInt] = Field(max_length=32)
    watched_ms: StrictInt = Field(ge=0, le=86_400_000)
    dropped_frames: StrictInt | None = Field(default=None, ge=0)
    client_shown_at: AwareDatetime | None = None
    client_answered_at: AwareDatetime | None = None


class AnswerAck(BaseModel):
    trial_id: int
    stored: Literal[True] = True
    duplicate: bool = Field(description="True when this identical answer was already stored")
    received_at: datetime
    answered: int
    total: int


class DemographicsBody(BaseModel):
    model_config = ConfigDict(extra="forbid")

    gender: Literal["female", "male", "other", "prefer_not_to_say"] | None = None
    age: StrictInt | None = Field(default=None, ge=18, le=120)
