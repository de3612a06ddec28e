"""Session tokens: 256 random bits for the participant, only their SHA-256 in the database."""

from __future__ import annotations

import hashlib
import secrets

__all__ = ["hash_token", "new_token"]


def new_token() -> str:
    """A fresh URL-safe token of 32 random bytes (256 bits)."""
    return secrets.token_urlsafe(32)


def hash_token(token: str) -> str:
    """SHA-256 hex digest: a leaked database does not give out usable tokens."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()
