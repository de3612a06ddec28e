"""Who may use the researcher routes: ``require_researcher``, sessions and CSRF.

Two ways in, checked in this order:

* ``Authorization: Bearer TOKEN`` with an API token (``demeanor users token EMAIL``), for scripts;
* the signed session cookie of Starlette's ``SessionMiddleware``, set by the /admin login form,
  for the HTML pages.

Without either, JSON routes answer 401 (with ``WWW-Authenticate: Bearer``) and /admin pages
redirect to the login page. Every form POST carries the session's CSRF token, checked with
``require_csrf``. The cookie's signing key is ``Settings.secret_key`` or, when unset, a random key
generated once and kept in ``data_dir`` so sessions survive a restart and all local workers agree.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Annotated
from urllib.parse import quote

from fastapi import Depends, FastAPI, Form, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker
from starlette.middleware.sessions import SessionMiddleware

from service.accounts import ensure_initial_admin, verify_bearer
from service.config import Settings
from service.db.engine import session_scope
from service.db.models.auth import User
from service.db.repositories.accounts import get_user
from service.errors import Unauthorized
from service.web.deps import DbSession

__all__ = [
    "CSRF_FIELD",
    "LOGIN_PATH",
    "SECRET_KEY_FILE",
    "SESSION_COOKIE",
    "SESSION_MAX_AGE_S",
    "bootstrap_admin",
    "csrf_token",
    "install_sessions",
    "require_csrf",
    "require_researcher",
    "resolve_secret_key",
    "sign_in",
    "sign_out",
]

LOGIN_PATH = "/admin/login"
SESSION_COOKIE = "demeanor_session"
SESSION_MAX_AGE_S = 8 * 3600  # a working day
SECRET_KEY_FILE = "secret_key"
CSRF_FIELD = "csrf_token"
_CSRF_KEY = "csrf"
_USER_KEY = "user_id"

_bearer = HTTPBearer(auto_error=False, description="An API token from `demeanor users token`")


def resolve_secret_key(settings: Settings) -> str:
    """``settings.secret_key``, else the key in ``data_dir/secret_key`` (created if missing)."""
    if settings.secret_key is not None:
        key = settings.secret_key.get_secret_value()
        if len(key) < 32:
            raise ValueError(
                f"DEMEANOR_SECRET_KEY has {len(key)} characters; at least 32 are required"
            )
        return key
    path = Path(settings.data_dir) / SECRET_KEY_FILE
    if not path.is_file():
        _create_key_file(path)
    key = path.read_text(encoding="utf-8").strip()
    if len(key) < 32:
        raise ValueError(
            f"the session key in {path} has {len(key)} characters; at least 32 are required "
            "(delete the file to have a new one generated, or set DEMEANOR_SECRET_KEY)"
        )
    return key


def _create_key_file(path: Path) -> None:
    """Write a new random key to ``path`` unless another process wins the race to create it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = path.with_name(f".{path.name}.{secrets.token_hex(6)}")
    fd = os.open(scratch, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(secrets.token_urlsafe(48))
    try:
        # link() creates the name only if it does not exist yet: of several workers starting
        # together exactly one key wins, complete, and everyone reads that one.
        os.link(scratch, path)
    except FileExistsError:
        pass
    finally:
        scratch.unlink()


def install_sessions(app: FastAPI, settings: Settings) -> None:
    """Add the signed-cookie ``SessionMiddleware`` used by the researcher pages."""
    app.add_middleware(
        SessionMiddleware,
        secret_key=resolve_secret_key(settings),
        session_cookie=SESSION_COOKIE,
        max_age=SESSION_MAX_AGE_S,
        same_site="lax",
        https_only=settings.https_only_cookies,
    )


def _session(request: Request) -> dict[str, object]:
    # Without SessionMiddleware there is no session: behave as signed out rather than crash.
    return request.session if "session" in request.scope else {}


def require_researcher(
    request: Request,
    session: DbSession,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> User:
    """The signed-in researcher (or admin); 401, or a redirect to the login page, otherwise."""
    if credentials is not None:
        try:
            return verify_bearer(session, credentials.credentials)
        except Unauthorized as exc:
            raise HTTPException(
                status_code=401, detail=exc.detail, headers={"WWW-Authenticate": "Bearer"}
            ) from exc
    user_id = _session(request).get(_USER_KEY)
    if isinstance(user_id, int):
        user = get_user(session, user_id)
        if user is not None:
            return user
    if request.url.path.startswith("/admin"):
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        raise HTTPException(
            status_code=303, headers={"Location": f"{LOGIN_PATH}?next={quote(target, safe='')}"}
        )
    raise HTTPException(
        status_code=401,
        detail="authentication required: send 'Authorization: Bearer TOKEN' (an API token from "
        "`demeanor users token EMAIL`) or sign in at " + LOGIN_PATH,
        headers={"WWW-Authenticate": "Bearer"},
    )


def csrf_token(request: Request) -> str:
    """The session's CSRF token, created on first use (this sets the session cookie)."""
    store = _session(request)
    token = store.get(_CSRF_KEY)
    if not isinstance(token, str):
        token = secrets.token_urlsafe(32)
        store[_CSRF_KEY] = token
    return token


def require_csrf(
    request: Request, csrf_token: Annotated[str | None, Form(alias=CSRF_FIELD)] = None
) -> None:
    """403 unless the form's ``csrf_token`` equals the one kept in the session."""
    expected = _session(request).get(_CSRF_KEY)
    if not csrf_token or not isinstance(expected, str):
        raise HTTPException(status_code=403, detail=f"form field {CSRF_FIELD} is missing")
    if not secrets.compare_digest(csrf_token.encode(), expected.encode()):
        raise HTTPException(
            status_code=403, detail=f"form field {CSRF_FIELD} does not match this session"
        )


def sign_in(request: Request, user: User) -> None:
    """Start a fresh session for ``user`` (a new CSRF token too, against session fixation)."""
    store = _session(request)
    store.clear()
    store[_USER_KEY] = user.id
    store[_CSRF_KEY] = secrets.token_urlsafe(32)


def sign_out(request: Request) -> None:
    _session(request).clear()


def bootstrap_admin(factory: sessionmaker[Session], settings: Settings) -> User | None:
    """On start: create the first account from DEMEANOR_ADMIN_EMAIL / _PASSWORD if none exists.

    Two workers starting together may both try; the loser's insert fails on the unique e-mail
    and is ignored.
    """
    password = settings.admin_password.get_secret_value() if settings.admin_password else None
    if not settings.admin_email or not password:
        return None
    try:
        with session_scope(factory) as session:
            return ensure_initial_admin(session, settings.admin_email, password)
    except IntegrityError:
        return None
