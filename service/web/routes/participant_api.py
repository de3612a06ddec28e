"""The participant API: sign-up, session state, answers, demographics, completion."""

from __future__ import annotations

from dataclasses import asdict
from typing import Annotated, Any

from fastapi import APIRouter, Header, Path, Response, status

from service.studies import sessions
from service.web.deps import DbSession
from service.web.schemas.participant import (
    AnswerAck,
    AnswerBody,
    CompletionOut,
    DemographicsBody,
    SessionCreate,
    SessionOut,
    SessionStateOut,
)
from service.web.schemas.text import Slug

router = APIRouter(prefix="/api/v1", tags=["participant"])

# Any text is accepted as a token: one of the wrong length or alphabet is as unknown as any
# other (404 "unknown session token"), so the answer never depends on what was guessed.
Token = Annotated[str, Path()]
# Ids are 32-bit integer columns on both databases: a larger number is a 422, never a 500.
MAX_ID = 2**31 - 1
TrialId = Annotated[int, Path(ge=1, le=MAX_ID)]


def _session_json(view: sessions.SessionView) -> dict[str, Any]:
    data = asdict(view)
    data["trials"] = [asdict(t) for t in view.trials]
    return data


@router.get("/studies/{slug}", responses={404: {"description": "No such study (or a draft)"}})
def get_study(slug: Slug, db: DbSession) -> dict[str, Any]:
    """A study's public description: status, texts, items, trials per participant."""
    return sessions.public_study(db, slug)


@router.post(
    "/studies/{slug}/sessions",
    status_code=status.HTTP_201_CREATED,
    response_model=SessionOut,
    responses={
        200: {"description": "The same worker while in progress: resumed", "model": SessionOut},
        404: {"description": "No such study"},
        409: {"description": "Already completed, or the study is not open"},
    },
)
def create_session(
    slug: Slug,
    body: SessionCreate,
    db: DbSession,
    response: Response,
    user_agent: Annotated[str | None, Header()] = None,
) -> dict[str, Any]:
    """Sign up (balanced allocation of a dataset and its gaits) or resume."""
    view = sessions.start_session(
        db, slug, sessions.SignUp(**body.model_dump(), user_agent=user_agent)
    )
    if view.resumed:
        response.status_code = status.HTTP_200_OK
    return _session_json(view)


@router.get("/sessions/{token}", response_model=SessionStateOut)
def get_session(token: Token, db: DbSession) -> dict[str, Any]:
    """The session's state for a resume: trials, which are answered, the next one."""
    return _session_json(sessions.get_session(db, token))


@router.post(
    "/sessions/{token}/trials/{trial_id}/response",
    status_code=status.HTTP_201_CREATED,
    response_model=AnswerAck,
    responses={
        200: {"description": "The identical answer was already stored", "model": AnswerAck},
        409: {"description": "A different answer is already stored; never overwritten"},
    },
)
def post_response(
    token: Token, trial_id: TrialId, body: AnswerBody, db: DbSession, response: Response
) -> dict[str, Any]:
    """Store one trial's answer (idempotent; a conflicting answer is a 409)."""
    outcome = sessions.submit_answer(
        db,
        token,
        trial_id,
        sessions.AnswerIn(
            ratings=dict(body.ratings),
            watched_ms=body.watched_ms,
            dropped_frames=body.dropped_frames,
            client_shown_at=body.client_shown_at,
            client_answered_at=body.client_answered_at,
        ),
    )
    if not outcome.created:
        response.status_code = status.HTTP_200_OK
    return answer_ack(outcome)


def answer_ack(outcome: sessions.AnswerOutcome) -> dict[str, Any]:
    """The acknowledgement of a stored answer: ``AnswerAck``'s fields, in its order (the
    participant lane serialises this dict itself)."""
    return {
        "trial_id": outcome.trial_id,
        "stored": True,
        "duplicate": not outcome.created,
        "received_at": outcome.received_at,
        "answered": outcome.answered,
        "total": outcome.total,
    }


@router.post("/sessions/{token}/demographics")
def post_demographics(token: Token, body: DemographicsBody, db: DbSession) -> dict[str, Any]:
    """Optional gender and age; null means not answered."""
    return sessions.record_demographics(db, token, gender=body.gender, age=body.age)


@router.post(
    "/sessions/{token}/complete",
    response_model=CompletionOut,
    responses={409: {"description": "Trials are still unanswered"}},
)
def complete(token: Token, db: DbSession) -> dict[str, Any]:
    """Finish: the completion code and where to send the worker (MTurk or Prolific)."""
    return asdict(sessions.complete_session(db, token))
