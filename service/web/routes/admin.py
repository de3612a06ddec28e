"""Researcher routes: the /admin sign-in and landing pages, researcher JSON and CSV exports.

``router`` is the one object app.py includes. It joins a public router (the login form only) and
a protected one that gets ``require_researcher`` once, where it is included below, so no route
added to ``protected`` can forget it.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from itertools import chain
from typing import Annotated, Any, Literal
from urllib.parse import quote

from fastapi import APIRouter, Depends, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response, StreamingResponse
from sqlalchemy.orm import Session

from service.accounts import authenticate
from service.accounts.throttle import LoginThrottle
from service.csv_safety import csv_lines
from service.db.models.auth import User
from service.db.repositories.accounts import study_progress
from service.errors import NotFound
from service.exports import EXPORTERS
from service.web.auth import csrf_token, require_csrf, require_researcher, sign_in, sign_out
from service.web.deps import DbSession
from service.web.schemas.text import control_character_reason
from service.web.templating import get_templates

__all__ = ["EXPORT_KINDS", "protected", "public", "router"]

EXPORT_KINDS = ("labels", "responses", "participants", "features")
# Deliberately one message for an unknown e-mail and a wrong password.
LOGIN_REFUSED = "The e-mail address or the password is not correct."

public = APIRouter(include_in_schema=False)
protected = APIRouter()


_THROTTLE_LOCK = threading.Lock()


def _throttle(request: Request) -> LoginThrottle:
    """The app's sign-in throttle, made on first use (one per app, so tests do not share it)."""
    state = request.app.state
    with _THROTTLE_LOCK:
        if not hasattr(state, "login_throttle"):
            state.login_throttle = LoginThrottle()
        throttle: LoginThrottle = state.login_throttle
    return throttle


def _safe_next(target: str | None) -> str:
    """A same-site path to return to after sign-in; anything else becomes /admin."""
    if not target or not target.startswith("/") or target.startswith("//") or "\\" in target:
        return "/admin"
    return target


def _login_page(request: Request, *, status_code: int, next_: str, email: str = "",
                error: str | None = None) -> HTMLResponse:
    context: dict[str, Any] = {
        "csrf_token": csrf_token(request),
        "next": _safe_next(next_),
        "email": email,
        "error": error,
    }
    return get_templates().TemplateResponse(
        request, "admin/login.html", context, status_code=status_code
    )


@public.get("/admin/login", response_class=HTMLResponse)
def login_form(request: Request, next: str = "/admin") -> HTMLResponse:
    return _login_page(request, status_code=200, next_=next)


@public.post("/admin/login", dependencies=[Depends(require_csrf)], response_model=None)
def login(
    request: Request,
    db: DbSession,
    email: Annotated[str, Form(max_length=320)],
    password: Annotated[str, Form(max_length=1024)],
    next: Annotated[str, Form(max_length=2000)] = "/admin",
) -> Response:
    if control_character_reason(email) is not None:
        # Refused before any lookup: PostgreSQL cannot even compare text holding a NUL.
        return _login_page(
            request, status_code=400, next_=next,
            error="The e-mail address contains a control character.",
        )
    throttle = _throttle(request)
    email_key = "email:" + email.strip().lower()
    keys = (email_key, "client:" + (request.client.host if request.client else "unknown"))
    wait = throttle.retry_after(keys)
    if wait > 0:
        minutes = max(1, math.ceil(wait / 60))
        response = _login_page(
            request, status_code=429, next_=next, email=email,
            error=f"Too many failed sign-ins. Try again in {minutes} minute(s).",
        )
        response.headers["Retry-After"] = str(math.ceil(wait))
        return response
    user = authenticate(db, email, password)
    if user is None:
        throttle.failed(keys)
        return _login_page(request, status_code=401, next_=next, email=email, error=LOGIN_REFUSED)
    throttle.succeeded(email_key)
    sign_in(request, user)
    return RedirectResponse(_safe_next(next), status_code=303)


Researcher = Annotated[User, Depends(require_researcher)]


@protected.get("/admin", response_class=HTMLResponse, include_in_schema=False)
def admin_home(request: Request, db: DbSession, user: Researcher) -> HTMLResponse:
    context: dict[str, Any] = {
        "studies": study_progress(db),
        "user_email": user.email,
        "user_role": user.role,
        "csrf_token": csrf_token(request),
        "export_kinds": EXPORT_KINDS,
    }
    return get_templates().TemplateResponse(request, "admin/index.html", context)


@protected.post(
    "/admin/logout", dependencies=[Depends(require_csrf)], include_in_schema=False
)
def logout(request: Request) -> RedirectResponse:
    sign_out(request)
    return RedirectResponse("/admin/login", status_code=303)


@protected.get("/api/v1/admin/studies", tags=["researcher"])
def list_studies(db: DbSession) -> list[dict[str, Any]]:
    """Every study with its participants counted by status (in progress, completed, abandoned)."""
    return [
        {
            "slug": p.slug,
            "title": p.title,
            "status": p.status,
            "participants": {
                "in_progress": p.in_progress,
                "completed": p.completed,
                "abandoned": p.abandoned,
            },
        }
        for p in study_progress(db)
    ]


ExportKind = Literal["labels", "responses", "participants", "features"]
# Rows per streamed chunk: small enough to start at once, large enough to keep overhead low.
_CHUNK_ROWS = 200


def _open_export(session: Session, kind: str, slug: str) -> tuple[list[str], Iterator[Any]]:
    """The columns and rows of an export, with its first row already read.

    Reading one row runs the exporter's checks (the study exists; labels exist) now, so they
    become a clean 404 instead of a stream that breaks after its status line was sent.
    """
    try:
        columns, rows = EXPORTERS[kind](session, slug)
        iterator = iter(rows)
        first = next(iterator, None)
    except ValueError as exc:
        if kind != "labels":
            raise
        raise NotFound(f"no labels yet for study {slug!r}: {exc}") from exc
    return list(columns), iterator if first is None else chain([first], iterator)


@protected.get(
    "/api/v1/studies/{slug}/export/{kind}.csv",
    tags=["researcher"],
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {}}, "description": "The CSV, streamed"},
        404: {"description": "No such study, or no labels yet"},
    },
)
def export_csv(slug: str, kind: ExportKind, request: Request) -> StreamingResponse:
    """A study's data as CSV (the same exports as ``demeanor export``), streamed row by row.

    Text cells are neutralised against spreadsheet formulas.
    """
    # The stream outlives the request-scoped session, so it reads through its own session,
    # closed when the last row has been sent (or the client goes away).
    session: Session = request.app.state.sessionmaker()
    try:
        columns, rows = _open_export(session, kind, slug)
    except BaseException:
        session.close()
        raise

    def body() -> Iterator[str]:
        try:
            chunk: list[str] = []
            for line in csv_lines(columns, rows):
                chunk.append(line)
                if len(chunk) >= _CHUNK_ROWS:
                    yield "".join(chunk)
                    chunk.clear()
            if chunk:
                yield "".join(chunk)
        finally:
            session.close()

    filename = quote(f"{slug}-{kind}.csv")
    return StreamingResponse(
        body(),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": f"attachment; filename*=UTF-8''{filename}"},
    )


router = APIRouter()
router.include_router(public)
router.include_router(protected, dependencies=[Depends(require_researcher)])
