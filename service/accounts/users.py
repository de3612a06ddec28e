"""Use cases for researcher accounts: create, sign in, API tokens, the first admin.

Each function works inside the caller's unit of work: it flushes, never commits (the request's
session or the CLI's ``session_scope`` commits once).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy.orm import Session

from service.accounts.passwords import hash_password, needs_rehash, verify_password
from service.accounts.tokens import new_token, token_digest
from service.db.base import utcnow
from service.db.models.auth import ROLES, ApiToken, User
from service.db.repositories import accounts as repo
from service.errors import Conflict, NotFound, Unauthorized

__all__ = [
    "INVALID_TOKEN",
    "IssuedToken",
    "authenticate",
    "create_user",
    "ensure_initial_admin",
    "issue_token",
    "normalise_email",
    "revoke_token",
    "verify_bearer",
]

# One message for unknown, revoked and malformed tokens: the caller learns nothing about which.
INVALID_TOKEN = "invalid or revoked API token"
_EMAIL = re.compile(r"^[^@\s]+@[^@\s]+$")
# last_used_at is refreshed at most this often, so a script hammering an export does not turn
# every read into a write (and a SQLite write lock).
LAST_USED_RESOLUTION = timedelta(minutes=1)


@dataclass(frozen=True)
class IssuedToken:
    """A new API token; ``token`` is the only copy and is shown once."""

    token: str
    token_id: int
    email: str
    name: str


def normalise_email(email: str) -> str:
    """Trimmed and lower-cased; ``ValueError`` naming the value when it is not an address."""
    cleaned = email.strip().lower()
    if not _EMAIL.match(cleaned) or len(cleaned) > 320:
        raise ValueError(f"email {email!r} is not an address of the form name@domain")
    return cleaned


def create_user(session: Session, email: str, password: str, role: str = "researcher") -> User:
    """Add an account; ``Conflict`` if the e-mail is taken, ``ValueError`` for bad input."""
    if role not in ROLES:
        raise ValueError(f"role {role!r} is not one of {', '.join(ROLES)}")
    address = normalise_email(email)
    if repo.get_user_by_email(session, address) is not None:
        raise Conflict(f"an account for {address} already exists")
    user = User(email=address, role=role, password_hash=hash_password(password))
    session.add(user)
    session.flush()
    return user


def authenticate(session: Session, email: str, password: str) -> User | None:
    """The account when e-mail and password match, else None (never saying which was wrong).

    An unknown e-mail still costs one argon2 verification. A hash made with older parameters is
    replaced by a fresh one on a successful sign-in.
    """
    try:
        address = normalise_email(email)
    except ValueError:
        address = None
    user = repo.get_user_by_email(session, address) if address else None
    if not verify_password(user.password_hash if user else None, password) or user is None:
        return None
    if needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
        session.flush()
    return user


def issue_token(session: Session, email: str, name: str = "cli") -> IssuedToken:
    """Create an API token for the account ``email``; only its digest is stored."""
    address = normalise_email(email)
    user = repo.get_user_by_email(session, address)
    if user is None:
        raise NotFound(f"no account for {address}")
    name = name.strip() or "cli"
    if len(name) > 100:
        raise ValueError(f"token name has {len(name)} characters; at most 100 are allowed")
    token = new_token()
    row = ApiToken(user_id=user.id, token_hash=token_digest(token), name=name)
    session.add(row)
    session.flush()
    return IssuedToken(token=token, token_id=row.id, email=address, name=name)


def verify_bearer(session: Session, token: str, *, now: datetime | None = None) -> User:
    """The account a valid, unrevoked token belongs to; ``Unauthorized`` otherwise."""
    row = repo.get_token_by_hash(session, token_digest(token)) if token else None
    if row is None or row.revoked_at is not None:
        raise Unauthorized(INVALID_TOKEN)
    user = repo.get_user(session, row.user_id)
    if user is None:
        raise Unauthorized(INVALID_TOKEN)
    now = now or utcnow()
    if row.last_used_at is None or now - row.last_used_at >= LAST_USED_RESOLUTION:
        row.last_used_at = now
        session.flush()
    return user


def revoke_token(session: Session, token_id: int) -> None:
    """Mark a token revoked (kept for the audit trail); ``NotFound`` for an unknown id."""
    row = session.get(ApiToken, token_id)
    if row is None:
        raise NotFound(f"no API token with id {token_id}")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        session.flush()


def ensure_initial_admin(session: Session, email: str | None, password: str | None) -> User | None:
    """Create the first account (role admin) when none exists and both values are given.

    There is no default password: without ``DEMEANOR_ADMIN_EMAIL`` and
    ``DEMEANOR_ADMIN_PASSWORD`` nothing is created. Returns the new account, or None.
    """
    if not email or not password or repo.count_users(session) > 0:
        return None
    return create_user(session, email, password, role="admin")
