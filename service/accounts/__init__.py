"""Researcher accounts: argon2 passwords, API tokens stored as SHA-256 digests, the first admin."""

from service.accounts.passwords import hash_password, needs_rehash, verify_password
from service.accounts.tokens import new_token, token_digest
from service.accounts.users import (
    INVALID_TOKEN,
    IssuedToken,
    authenticate,
    create_user,
    ensure_initial_admin,
    issue_token,
    normalise_email,
    revoke_token,
    verify_bearer,
)

__all__ = [
    "INVALID_TOKEN",
    "IssuedToken",
    "authenticate",
    "create_user",
    "ensure_initial_admin",
    "hash_password",
    "issue_token",
    "needs_rehash",
    "new_token",
    "normalise_email",
    "revoke_token",
    "token_digest",
    "verify_bearer",
    "verify_password",
]
