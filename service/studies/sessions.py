"""The participant's journey: sign-up with balanced allocation, answers, completion.

Rules (issue 3):

* One worker (platform + worker id) takes a study once. A return while in progress resumes the
  same trials with a new token (only token hashes are stored, so an old token cannot be handed
  out again). The newest ``MAX_LIVE_TOKENS`` tokens keep working (other tabs or devices of the
  same worker); older ones are revoked, so tokens do not pile up. A page holding a revoked
  token gets 404 "unknown session token" and signs the same worker up again (study.js does).
  A return after completion is a 409. A session abandoned by inactivity that returns is
  re-activated with its same trials and its gaits re-counted.
* An MTurk preview (``assignmentId=ASSIGNMENT_ID_NOT_AVAILABLE``) allocates nothing.
* Only an open study takes new participants; a paused one still lets sessions in progress
  resume, answer and complete; a closed or draft one refuses everything.
* An answer is stored once and never changed: the same ratings again are acknowledged (200),
  different ratings for an answered trial are a 409.
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, NamedTuple, Protocol
from urllib.parse import urlencode

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.core.study.assignment import Allocation, allocate
from service.core.study.design import attention_passed, items_from_json, validate_ratings
from service.db.base import utcnow
from service.db.engine import begin_write
from service.db.models.study import (
    RUNNING_STATUSES,
    Answer,
    Participant,
    ParticipantStatus,
    Study,
    StudyStatus,
    Trial,
    TrialKind,
)
from service.db.repositories import assignment as assignment_repo
from service.db.repositories import responses as responses_repo
from service.db.repositories import study as study_repo
from service.errors import BadRequest, Conflict, NotFound, Unprocessable
from service.studies.tokens import hash_token, new_token

__all__ = [
    "MAX_LIVE_TOKENS",
    "MTURK_PREVIEW_ASSIGNMENT_ID",
    "PLATFORMS",
    "TOKEN_LENGTHS",
    "AnswerIn",
    "AnswerOutcome",
    "Completion",
    "NewTrial",
    "SessionView",
    "SignUp",
    "StudyTexts",
    "TrialView",
    "answer_values",
    "check_sign_up",
    "complete_session",
    "completion_for",
    "get_session",
    "is_mturk_preview",
    "new_participant",
    "new_session_view",
    "participant_values",
    "planned_trials",
    "public_study",
    "record_demographics",
    "session_stimulus_ids",
    "session_view",
    "start_session",
    "stimulus_url",
    "submit_answer",
    "sweep_abandoned",
    "worker_status",
]

MTURK_PREVIEW_ASSIGNMENT_ID = "ASSIGNMENT_ID_NOT_AVAILABLE"
# Live tokens per participant: enough for a few tabs or devices at once, bounded so repeated
# resumes do not grow the table (each resume mints one).
MAX_LIVE_TOKENS = 3
# Issued tokens are 43 characters; anything far outside is unknown without a lookup.
TOKEN_LENGTHS = range(16, 129)
PLATFORMS = ("mturk", "prolific", "direct")
PROLIFIC_COMPLETE_URL = "https://app.prolific.com/submissions/complete"


@dataclass(frozen=True)
class SignUp:
    """Who is signing up, with the platform's ids (MTurk or Prolific URL parameters)."""

    platform: str = "direct"
    worker_id: str | None = None
    assignment_id: str | None = None
    hit_id: str | None = None
    turk_submit_to: str | None = None
    prolific_study_id: str | None = None
    prolific_session_id: str | None = None
    user_agent: str | None = None


@dataclass(frozen=True)
class TrialView:
    id: int
    position: int
    kind: str
    stimulus_id: int
    stimulus_url: str
    items: list[dict[str, Any]]
    instruction: str | None
    answered: bool
    answer: dict[str, int] | None


@dataclass(frozen=True)
class Completion:
    completion_code: str
    redirect_url: str | None


@dataclass(frozen=True)
class SessionView:
    """What a front end needs to run (or resume) a session.

    The fields are in the order of the API's ``SessionOut``, so the dataclass serialised as it
    is (the participant lane does, with orjson) gives the same JSON as the route.
    """

    status: str
    resumed: bool
    study: dict[str, Any]
    dataset: str
    trials: list[TrialView]
    next_trial_index: int | None
    completion: Completion | None = None
    demographics: dict[str, Any] | None = None
    token: str | None = None


@dataclass(frozen=True)
class AnswerIn:
    ratings: dict[str, object]
    watched_ms: int
    dropped_frames: int | None = None
    client_shown_at: datetime | None = None
    client_answered_at: datetime | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class AnswerOutcome:
    created: bool
    trial_id: int
    received_at: datetime
    answered: int
    total: int


def stimulus_url(stimulus_id: int) -> str:
    return f"/api/v1/stimuli/{stimulus_id}.json"


class StudyTexts(Protocol):
    """What a session view shows of a study (a ``Study`` row, or the lane's ``StudyRow``)."""

    @property
    def slug(self) -> str: ...
    @property
    def title(self) -> str: ...
    @property
    def description(self) -> str: ...
    @property
    def status(self) -> str: ...
    @property
    def consent_text(self) -> str: ...
    @property
    def instructions_text(self) -> str: ...
    @property
    def items(self) -> list[dict[str, Any]]: ...


class NewTrial(NamedTuple):
    """A trial just written, as a new session's view needs it."""

    id: int
    position: int
    kind: str
    stimulus_id: int
    attention_instruction: str | None


def _study_texts(study: StudyTexts) -> dict[str, Any]:
    return {
        "slug": study.slug,
        "title": study.title,
        "description": study.description,
        "status": study.status,
        "consent_text": study.consent_text,
        "instructions_text": study.instructions_text,
        "items": list(study.items),
    }


def _completion(study: Study, participant: Participant) -> Completion:
    return completion_for(
        study.completion_code,
        study.prolific_completion_url,
        platform=participant.platform,
        assignment_id=participant.assignment_id,
        turk_submit_to=participant.turk_submit_to,
    )


def completion_for(
    code: str,
    prolific_completion_url: str | None,
    *,
    platform: str,
    assignment_id: str | None,
    turk_submit_to: str | None,
) -> Completion:
    """The completion code and where the platform wants the worker sent afterwards."""
    redirect: str | None = None
    if platform == "prolific":
        default = f"{PROLIFIC_COMPLETE_URL}?{urlencode({'cc': code})}"
        redirect = prolific_completion_url or default
    elif platform == "mturk" and turk_submit_to:
        query = urlencode({"assignmentId": assignment_id or "", "completion_code": code})
        redirect = f"{turk_submit_to.rstrip('/')}/mturk/externalSubmit?{query}"
    return Completion(completion_code=code, redirect_url=redirect)


def _view(
    session: Session, study: Study, participant: Participant, *, token: str | None, resumed: bool
) -> SessionView:
    dataset_name = ""
    for dataset in study_repo.list_datasets(session, study.id):
        if dataset.id == participant.dataset_id:
            dataset_name = dataset.name
    rows = responses_repo.participant_trials(session, participant.id)
    return session_view(study, participant, dataset_name, rows, token=token, resumed=resumed)


def session_view(
    study: Study,
    participant: Participant,
    dataset_name: str,
    rows: Sequence[tuple[Trial, Answer | None]],
    *,
    token: str | None,
    resumed: bool,
) -> SessionView:
    """What a front end needs: the study's texts and items, the trials with their answers."""
    items = list(study.items)
    trials: list[TrialView] = []
    next_index: int | None = None
    for index, (trial, answer) in enumerate(rows):
        if answer is None and next_index is None:
            next_index = index
        trials.append(_trial_view(trial, items, None if answer is None else answer.ratings))
    completed = participant.status == ParticipantStatus.COMPLETED.value
    return SessionView(
        token=token,
        resumed=resumed,
        status=participant.status,
        study=_study_texts(study),
        dataset=dataset_name,
        trials=trials,
        next_trial_index=next_index,
        completion=_completion(study, participant) if completed else None,
        demographics=participant.demographics,
    )


def new_session_view(
    study: StudyTexts, dataset_name: str, trials: Sequence[NewTrial], *, token: str
) -> SessionView:
    """The view of a session just allocated: in progress, nothing answered yet.

    The same as :func:`session_view` of the new rows (tested), without them: the participant
    lane builds it from the values it wrote.
    """
    items = list(study.items)
    return SessionView(
        token=token,
        resumed=False,
        status=ParticipantStatus.IN_PROGRESS.value,
        study=_study_texts(study),
        dataset=dataset_name,
        trials=[_trial_view(trial, items, None) for trial in trials],
        next_trial_index=0 if trials else None,
    )


def _trial_view(
    trial: Trial | NewTrial, items: list[dict[str, Any]], ratings: dict[str, Any] | None
) -> TrialView:
    """One trial as a front end sees it; ``ratings`` is its stored answer, None if unanswered."""
    return TrialView(
        id=trial.id,
        position=trial.position,
        kind=trial.kind,
        stimulus_id=trial.stimulus_id,
        stimulus_url=stimulus_url(trial.stimulus_id),
        items=items,
        instruction=trial.attention_instruction,
        answered=ratings is not None,
        answer=None if ratings is None else dict(ratings),
    )


def is_mturk_preview(sign_up: SignUp) -> bool:
    return sign_up.platform == "mturk" and sign_up.assignment_id == MTURK_PREVIEW_ASSIGNMENT_ID


def check_sign_up(sign_up: SignUp) -> str:
    """The worker id to sign up (generated for a direct visitor without one), or Unprocessable."""
    if sign_up.platform not in PLATFORMS:
        raise Unprocessable(f"platform is {sign_up.platform!r}; allowed: {list(PLATFORMS)}")
    if sign_up.worker_id:
        return sign_up.worker_id
    if sign_up.platform != "direct":
        raise Unprocessable(f"worker_id is required for platform {sign_up.platform!r}")
    # A direct visitor without an id gets one of their own; they resume with their token.
    return f"direct-{secrets.token_hex(8)}"


def participant_values(
    study_id: int, dataset_id: int, sign_up: SignUp, worker_id: str
) -> dict[str, Any]:
    """A new participant's columns (but its timestamps), as both sign-up paths write them."""
    return {
        "study_id": study_id,
        "dataset_id": dataset_id,
        "platform": sign_up.platform,
        "worker_id": worker_id,
        "assignment_id": sign_up.assignment_id,
        "hit_id": sign_up.hit_id,
        "turk_submit_to": sign_up.turk_submit_to,
        "prolific_study_id": sign_up.prolific_study_id,
        "prolific_session_id": sign_up.prolific_session_id,
        "status": ParticipantStatus.IN_PROGRESS.value,
        "user_agent": (sign_up.user_agent or "")[:500] or None,
    }


def new_participant(
    study_id: int,
    dataset_id: int,
    sign_up: SignUp,
    worker_id: str,
    now: datetime,
) -> Participant:
    """A new participant (detached) as the reference sign-up creates it."""
    return Participant(
        **participant_values(study_id, dataset_id, sign_up, worker_id),
        started_at=now,
        last_active_at=now,
    )


def planned_trials(allocation: Allocation, checks: Sequence[Any]) -> list[dict[str, Any]]:
    """The trials of an allocation in order: kind and gait, attention checks with their text."""
    planned: list[dict[str, Any]] = []
    for trial in allocation.trials:
        row: dict[str, Any] = {"kind": trial.kind, "stimulus_id": trial.stimulus_id}
        if trial.check_index is not None:
            check = checks[trial.check_index]
            row["attention_instruction"] = str(check["instruction"])
            row["attention_expected"] = dict(check["expected"])
        planned.append(row)
    return planned


def _reactivate(session: Session, participant: Participant, now: datetime) -> None:
    # Counters change only under the study's allocation lock (taken again here when the caller
    # is an answer rather than a sign-up), so concurrent updates never interleave or deadlock.
    study = session.get(Study, participant.study_id)
    if study is not None:
        study_repo.require_study(session, study.slug, for_update=True)
    assignment_repo.adjust_counts(
        session, assignment_repo.rated_stimulus_ids(session, [participant.id]), +1
    )
    participant.status = ParticipantStatus.IN_PROGRESS.value
    participant.abandoned_at = None
    participant.last_active_at = now


def start_session(
    session: Session,
    slug: str,
    sign_up: SignUp,
    *,
    now: datetime | None = None,
    seed: int | None = None,
) -> SessionView:
    """Sign a worker up for study ``slug`` (201-worthy) or resume them (``resumed=True``).

    Holds the study's allocation lock for the rest of the unit of work (see
    ``service.db.repositories.assignment``); ``seed`` makes the tie-breaking reproducible.
    """
    now = now or utcnow()
    if is_mturk_preview(sign_up):
        raise BadRequest(
            "assignment_id is ASSIGNMENT_ID_NOT_AVAILABLE (an MTurk preview); accept the HIT "
            "to start the study: nothing is allocated for a preview"
        )
    worker_id = check_sign_up(sign_up)
    begin_write(session)
    study = study_repo.require_study(session, slug, for_update=True)
    existing = responses_repo.find_participant(session, study.id, sign_up.platform, worker_id)
    if existing is not None:
        return _resume(session, study, existing, now)
    if study.status != StudyStatus.OPEN.value:
        raise Conflict(
            f"study {slug!r} is {study.status}; it takes new participants only while open"
        )
    assignment_repo.release_abandoned(session, study, now)
    checks = list(study.attention_checks)
    datasets = assignment_repo.dataset_rows(session, study.id)
    try:
        allocation = allocate(
            assignment_repo.dataset_states(session, study.id, datasets),
            len(checks),
            assignment_repo.seeded_rng(seed),
        )
    except ValueError as exc:
        raise Conflict(f"study {slug!r} cannot allocate: {exc}") from exc
    token = new_token()
    participant = new_participant(study.id, allocation.dataset_id, sign_up, worker_id, now)
    session.add(participant)
    session.flush()
    responses_repo.add_token(session, participant, hash_token(token))
    planned = planned_trials(allocation, checks)
    trials = responses_repo.add_trials(session, participant, planned)
    assignment_repo.adjust_counts(session, allocation.stimulus_ids, +1)
    # Built from what was just written: a new session has its trials and no answers yet.
    dataset_name = next(name for id_, name, _ in datasets if id_ == allocation.dataset_id)
    return new_session_view(
        study,
        dataset_name,
        [NewTrial(t.id, t.position, t.kind, t.stimulus_id, t.attention_instruction)
         for t in trials],
        token=token,
    )


def _resume(
    session: Session, study: Study, participant: Participant, now: datetime
) -> SessionView:
    if participant.status == ParticipantStatus.COMPLETED.value:
        raise Conflict(
            f"worker {participant.worker_id!r} has already completed study {study.slug!r}; "
            "a study can be taken once"
        )
    if study.status not in RUNNING_STATUSES:
        raise Conflict(f"study {study.slug!r} is {study.status}; sessions cannot resume")
    if participant.status == ParticipantStatus.ABANDONED.value:
        _reactivate(session, participant, now)
    token = new_token()
    responses_repo.add_token(session, participant, hash_token(token))
    responses_repo.revoke_older_tokens(session, participant.id, keep=MAX_LIVE_TOKENS)
    participant.last_active_at = now
    session.flush()
    return _view(session, study, participant, token=token, resumed=True)


def _by_token(session: Session, token: str) -> tuple[Participant, Study]:
    if len(token) not in TOKEN_LENGTHS:
        raise NotFound("unknown session token")
    found = responses_repo.find_participant_and_study_by_token_hash(session, hash_token(token))
    if found is None:
        raise NotFound("unknown session token")
    return found


def _active(session: Session, study: Study, participant: Participant, now: datetime) -> None:
    """Allow writes only to live sessions of studies that are open or paused."""
    if study.status not in RUNNING_STATUSES:
        raise Conflict(f"study {study.slug!r} is {study.status}; no more answers are taken")
    if participant.status == ParticipantStatus.ABANDONED.value:
        _reactivate(session, participant, now)
    participant.last_active_at = now


def public_study(session: Session, slug: str) -> dict[str, Any]:
    """What a front end shows before sign-up: texts, items, how many trials to expect.

    Draft studies are not public (404); open, paused and closed ones are, with their status.
    """
    study = study_repo.get_study(session, slug)
    if study is None or study.status == StudyStatus.DRAFT.value:
        raise NotFound(f"no study with slug {slug!r}")
    datasets = study_repo.list_datasets(session, study.id)
    return {
        **_study_texts(study),
        "attention_checks": len(study.attention_checks),
        "trials_per_participant": sorted(
            {d.subset_size + len(study.attention_checks) for d in datasets}
        ),
    }


def session_stimulus_ids(session: Session, token: str) -> list[int]:
    """The gaits of a session's trials in trial order, each once: what its bundle holds.

    A session of a study that is not open or paused has none to show (404, as its clips).
    """
    participant, study = _by_token(session, token)
    if study.status not in RUNNING_STATUSES:
        raise NotFound(f"study {study.slug!r} is {study.status}; its clips are not served")
    ids = [trial.stimulus_id for trial, _ in responses_repo.participant_trials(session,
                                                                             participant.id)]
    return list(dict.fromkeys(ids))


def get_session(session: Session, token: str) -> SessionView:
    """The session's state for a resume: trials with answers, the next trial, the study texts."""
    participant, study = _by_token(session, token)
    return _view(session, study, participant, token=None, resumed=True)


def worker_status(session: Session, slug: str, platform: str, worker_id: str) -> str | None:
    """``None`` for a worker never seen in this study, else "in_progress", "completed" or
    "abandoned" (for the entry page to show resume or "already done" without allocating)."""
    study = study_repo.require_study(session, slug)
    participant = responses_repo.find_participant(session, study.id, platform, worker_id)
    return None if participant is None else participant.status


def submit_answer(
    session: Session,
    token: str,
    trial_id: int,
    answer_in: AnswerIn,
    *,
    now: datetime | None = None,
) -> AnswerOutcome:
    """Store the answer to one trial, once. ``created`` is False for an identical repeat.

    The hot path of a study, in four statements: one lookup (token, participant, study, trial
    and any stored answer, joined), the participant's activity update, one
    ``INSERT ... ON CONFLICT DO NOTHING`` and one count of the progress.
    """
    now = now or utcnow()
    if len(token) not in TOKEN_LENGTHS:
        raise NotFound("unknown session token")
    found = responses_repo.answer_context(session, hash_token(token), trial_id)
    if found is None:
        raise NotFound("unknown session token")
    participant, study, trial, existing = found
    if trial is None:
        raise NotFound(f"trial {trial_id} is not part of this session")
    try:
        ratings = validate_ratings(items_from_json(study.items), answer_in.ratings)
    except ValueError as exc:
        raise Unprocessable(str(exc)) from exc
    if answer_in.watched_ms < 0:
        raise Unprocessable(f"watched_ms is {answer_in.watched_ms}; expected >= 0")
    if existing is None:
        if participant.status == ParticipantStatus.COMPLETED.value:
            raise Conflict("this session is completed; it takes no more answers")
        _active(session, study, participant, now)
        try:
            values = answer_values(
                trial.id, trial.kind, trial.attention_expected, participant.id,
                ratings, answer_in, now,
            )
            created = responses_repo.insert_answer_once(session, values)
        except IntegrityError as exc:  # the trial vanished meanwhile (a foreign key)
            raise Conflict(
                f"trial {trial_id}: the answer could not be stored; send it again"
            ) from exc
        if created:
            return _outcome(session, participant, trial, now, created=True)
        refreshed = responses_repo.get_trial(session, participant.id, trial_id)
        existing = refreshed[1] if refreshed else None
        if existing is None:  # the concurrent insert was rolled back after all
            raise Conflict(f"trial {trial_id}: a concurrent answer interfered; send it again")
    if dict(existing.ratings) != ratings:
        raise Conflict(
            f"trial {trial_id} already has a different answer {dict(existing.ratings)}; "
            "answers are never overwritten"
        )
    return _outcome(session, participant, trial, existing.received_at, created=False)


def answer_values(
    trial_id: int,
    trial_kind: str,
    attention_expected: dict[str, Any] | None,
    participant_id: int,
    ratings: dict[str, int],
    answer_in: AnswerIn,
    now: datetime,
) -> dict[str, Any]:
    """The column values of a new answer (attention checks scored here, once)."""
    passed: bool | None = None
    if trial_kind == TrialKind.ATTENTION_CHECK.value:
        passed = attention_passed(attention_expected or {}, ratings)
    return {
        "trial_id": trial_id,
        "participant_id": participant_id,
        "ratings": ratings,
        "watched_ms": answer_in.watched_ms,
        "dropped_frames": answer_in.dropped_frames,
        "client_shown_at": answer_in.client_shown_at,
        "client_answered_at": answer_in.client_answered_at,
        "attention_passed": passed,
        "received_at": now,
    }


def _outcome(
    session: Session,
    participant: Participant,
    trial: Trial,
    received_at: datetime,
    *,
    created: bool,
) -> AnswerOutcome:
    # One COUNT: the progress, without loading every trial and answer.
    answered, total = responses_repo.progress(session, participant.id)
    return AnswerOutcome(
        created=created,
        trial_id=trial.id,
        received_at=received_at,
        answered=answered,
        total=total,
    )


def complete_session(
    session: Session, token: str, *, now: datetime | None = None
) -> Completion:
    """Finish the session once every trial is answered (idempotent afterwards)."""
    now = now or utcnow()
    participant, study = _by_token(session, token)
    if participant.status != ParticipantStatus.COMPLETED.value:
        answered, total = responses_repo.progress(session, participant.id)
        if answered < total:  # only now are the trials themselves read, for the message
            trials = responses_repo.participant_trials(session, participant.id)
            missing = [t.id for t, a in trials if a is None]
            raise Conflict(
                f"{len(missing)} of {len(trials)} trials are unanswered (trial ids {missing}); "
                "answer them before completing"
            )
        _active(session, study, participant, now)
        participant.status = ParticipantStatus.COMPLETED.value
        participant.completed_at = now
        session.flush()
    return _completion(study, participant)


GENDERS = ("female", "male", "other", "prefer_not_to_say")


def record_demographics(
    session: Session,
    token: str,
    *,
    gender: str | None,
    age: int | None,
    now: datetime | None = None,
) -> dict[str, Any]:
    """Store optional demographics (``None`` = not answered; "prefer_not_to_say" allowed)."""
    now = now or utcnow()
    if gender is not None and gender not in GENDERS:
        raise Unprocessable(f"gender is {gender!r}; allowed: {list(GENDERS)} or null")
    if age is not None and not 18 <= age <= 120:
        raise Unprocessable(f"age is {age}; allowed: 18..120 or null")
    participant, study = _by_token(session, token)
    if participant.status == ParticipantStatus.COMPLETED.value:
        raise Conflict("this session is completed; demographics can no longer change")
    _active(session, study, participant, now)
    participant.demographics = {"gender": gender, "age": age}
    session.flush()
    return dict(participant.demographics)


def sweep_abandoned(session: Session, *, now: datetime | None = None) -> int:
    """Release the stale sessions of every open or paused study (a periodic job may call it).

    Each study is locked in turn, as allocation does. Returns the number of sessions released.
    """
    now = now or utcnow()
    begin_write(session)
    released = 0
    slugs = list(
        session.scalars(
            select(Study.slug).where(
                Study.status.in_(RUNNING_STATUSES)
            )
        )
    )
    for slug in slugs:
        study = study_repo.require_study(session, slug, for_update=True)
        released += assignment_repo.release_abandoned(session, study, now)
    session.flush()
    return released
