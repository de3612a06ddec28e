"""The participant's pages: the study link, the MTurk preview and the "already completed" page.

``GET /s/{slug}`` reads the platform from the query string (``participant_entry``) and renders
one page that walks the participant through consent, optional demographics, instructions, the
trials and completion (``static/js/study.js`` drives it through the participant JSON API). An
MTurk preview shows the description and allocates nothing; a worker who already completed the
study gets a clear page instead. Study texts and ids reach the templates as data only, and the
templates autoescape everything (``service.web.templating``).
"""

from __future__ import annotations

from typing import Any
from urllib.parse import quote

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.routing import Mount

from service.core.study.design import DEFAULT_ANCHORS, items_from_json
from service.db.models.study import RUNNING_STATUSES, ParticipantStatus, Study, StudyStatus
from service.db.repositories.responses import find_participant
from service.db.repositories.study import get_study, list_datasets
from service.errors import DemeanorError
from service.web.deps import DbSession
from service.web.participant_entry import Entry, parse_entry
from service.web.schemas.text import MAX_SLUG_LENGTH, control_character_reason
from service.web.templating import STATIC_DIR, get_templates

__all__ = ["router"]

router = APIRouter(tags=["participant pages"], include_in_schema=False)
router.routes.append(Mount("/static", app=StaticFiles(directory=STATIC_DIR), name="static"))

GENDER_OPTIONS: tuple[tuple[str, str], ...] = (
    ("female", "Female"),
    ("male", "Male"),
    ("other", "Another gender"),
    ("prefer_not_to_say", "Prefer not to say"),
)
# Pages are per participant and change as they go; never let a proxy or the browser cache them.
# The policy allows only this origin's scripts and styles (the page's data travels as inert
# JSON, so no inline script is needed), lets MTurk frame the page (ExternalQuestion HITs run in
# an iframe on mturk.com) and lets forms post only here or to MTurk's submit endpoint.
_MTURK_ORIGINS = "https://www.mturk.com https://workersandbox.mturk.com"
_PAGE_HEADERS = {
    "Cache-Control": "no-store",
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; object-src 'none'; base-uri 'none'; "
        f"form-action 'self' {_MTURK_ORIGINS}; frame-ancestors 'self' {_MTURK_ORIGINS}"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


def _render(request: Request, name: str, context: dict[str, Any], status: int = 200) -> Response:
    return get_templates().TemplateResponse(
        request, name, context, status_code=status, headers=_PAGE_HEADERS
    )


def _message(
    request: Request,
    status: int,
    heading: str,
    paragraphs: list[str],
    study_title: str | None = None,
) -> Response:
    context = {"heading": heading, "paragraphs": paragraphs, "study_title": study_title}
    return _render(request, "participant/message.html", context, status)


def _items_json(study: Study) -> list[dict[str, Any]]:
    return [item.to_json() for item in items_from_json(study.items)]


def _page_config(slug: str, entry: Entry, study: Any) -> dict[str, Any]:
    """What study.js needs, rendered into the page as JSON (``|tojson`` escapes it for HTML)."""
    quoted = quote(slug, safe="")
    items = _items_json(study)
    return {
        "slug": slug,
        "platform": entry.platform,
        "worker_id": entry.worker_id,
        "platform_ids": entry.platform_ids,
        "mturk_submit_url": entry.mturk_submit_url,
        "api": {
            "sessions": f"/api/v1/studies/{quoted}/sessions",
            "session_base": "/api/v1/sessions/",
        },
        "completed_url": f"/s/{quoted}/completed",
        "demographics": True,
        "items": items,
        "items_by_name": {item["name"]: item for item in items},
        "scale": [{"value": i + 1, "label": label} for i, label in enumerate(DEFAULT_ANCHORS)],
    }


def _trials_hint(db: DbSession, study: Study) -> str:
    sizes = sorted({dataset.subset_size for dataset in list_datasets(db, study.id)})
    if not sizes:
        return "a few"
    return str(sizes[0]) if len(sizes) == 1 else f"{sizes[0]} to {sizes[-1]}"


def _study_or_page(request: Request, db: DbSession, slug: str) -> Study | Response:
    """The study at ``slug``, or the page saying why there is none.

    A slug no study can have is a 400, answered before the database sees it; an unknown one a
    404.
    """
    reason = control_character_reason(slug)
    if reason is None and len(slug) > MAX_SLUG_LENGTH:
        reason = f"is {len(slug)} characters long; at most {MAX_SLUG_LENGTH} are allowed"
    if reason is not None:
        return _message(request, 400, "This study link is not valid", [f"The slug {reason}."])
    study = get_study(db, slug)
    if study is None:
        return _message(
            request, 404, "Study not found", [f"There is no study at the address {slug!r}."]
        )
    return study


@router.get("/s/{slug}", response_class=HTMLResponse)
def study_entry(slug: str, request: Request, db: DbSession) -> Response:
    """The study link: MTurk, Prolific or direct entry (INTERFACES.md)."""
    study = _study_or_page(request, db, slug)
    if isinstance(study, Response):
        return study
    try:
        entry = parse_entry(request.query_params)
    except DemeanorError as exc:
        return _message(
            request, exc.status_code, "This study link is not valid", [exc.detail], study.title
        )
    if entry.preview:
        context = {"study": study, "trials_hint": _trials_hint(db, study)}
        return _render(request, "participant/preview.html", context)
    # A paused study lets sessions in progress go on (the API's rule) but takes no one new.
    if study.status not in RUNNING_STATUSES:
        return _not_open(request, study.title)
    can_start = study.status == StudyStatus.OPEN.value
    if entry.worker_id is not None:
        # A direct visitor's id lives in their browser; study.js asks the API and comes to
        # /completed on its 409. Platform workers are known here already.
        participant = find_participant(db, study.id, entry.platform, entry.worker_id)
        if participant is not None and participant.status == ParticipantStatus.COMPLETED.value:
            return _already_completed(request, study.title)
        if participant is None and not can_start:
            return _not_open(request, study.title)
        can_start = True  # open, or a session of theirs to resume
    config = _page_config(slug, entry, study)
    # False for a paused study and a direct visitor: study.js resumes a session this browser
    # holds, and otherwise shows that the study is not taking participants.
    config["can_start"] = can_start
    context = {"study": study, "gender_options": GENDER_OPTIONS, "config": config}
    return _render(request, "participant/study.html", context)


def _not_open(request: Request, study_title: str) -> Response:
    return _message(
        request,
        403,
        "This study is not taking participants",
        ["The study is not open at the moment. Please try again later."],
        study_title,
    )


def _already_completed(request: Request, study_title: str) -> Response:
    return _message(
        request,
        200,
        "You have already completed this study",
        [
            "Thank you: your answers were recorded. Each person takes this study once, "
            "so there is nothing more to do here.",
        ],
        study_title,
    )


@router.get("/s/{slug}/completed", response_class=HTMLResponse)
def study_already_completed(slug: str, request: Request, db: DbSession) -> Response:
    """Where the journey goes when the API refuses a sign-up with 409.

    The API says 409 both for a worker who already completed and for a study that stopped
    taking participants. This page is public and takes no credential, so it says only what is
    true of the study (not open: 403) and otherwise one neutral text for everyone: whether a
    given worker completed is never revealed here (QA 16). The ``platform`` and ``worker_id``
    that study.js appends are ignored. A browser that completed the study keeps its completion
    code in its own storage and shows it on the study link.
    """
    study = _study_or_page(request, db, slug)
    if isinstance(study, Response):
        return study
    if study.status not in RUNNING_STATUSES:
        return _not_open(request, study.title)
    return _message(
        request,
        200,
        "This study cannot start for you",
        [
            "Each person takes this study once. If you have already completed it, your answers "
            "are recorded and there is nothing more to do here.",
            "Otherwise the study may not be taking new participants at the moment: please open "
            "the study link again later. If this keeps happening, contact the researcher.",
        ],
        study.title,
    )
