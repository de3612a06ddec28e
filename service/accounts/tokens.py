"""API tokens: 256 random bits shown once, stored only as their SHA-256 digest.

A SHA-256 digest (not a slow password hash) is enough because the token is random and long: there
is nothing to guess, and a digest lets the bearer check be one indexed lookup.
"""

from __future__ import annotations

import hashlib
import secrets

__all__ = ["TOKEN_PREFIX", "new_token", "token_digest"]

# A recognisable prefix lets secret scanners and people spot a leaked token.
TOKEN_PREFIX = "dmr_"


def new_token() -> str:
    """A fresh token: the prefix and 32 random bytes, URL-safe base64 (43 characters)."""
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def token_digest(token: str) -> str:
    """The hex SHA-256 digest under which a token is stored and looked up."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()
