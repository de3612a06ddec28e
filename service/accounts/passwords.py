"""Password hashing with argon2id (argon2-cffi's recommended parameters).

Only the hash is ever stored. ``verify_password`` never raises for a wrong or malformed hash, so a
caller cannot tell the reasons for a refusal apart by the exception they would get.
"""

from __future__ import annotations

from functools import lru_cache

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

__all__ = [
    "MAX_PASSWORD_LENGTH",
    "MIN_PASSWORD_LENGTH",
    "check_password_policy",
    "hash_password",
    "needs_rehash",
    "verify_password",
]

MIN_PASSWORD_LENGTH = 10
# argon2 accepts any length; a cap stops a megabyte "password" from costing a request CPU time.
MAX_PASSWORD_LENGTH = 1024

_HASHER = PasswordHasher()


@lru_cache(maxsize=1)
def _dummy_hash() -> str:
    # Verified against when the e-mail is unknown, so an unknown account costs the same time as
    # a wrong password and the response time does not reveal which accounts exist. Built on first
    # use, not at import.
    return _HASHER.hash("not a real password: equalises the timing of unknown accounts")


def check_password_policy(password: str) -> None:
    """Raise ``ValueError`` naming the length received and the allowed range."""
    if not isinstance(password, str):
        raise ValueError(f"password must be a string, got {type(password).__name__}")
    if not MIN_PASSWORD_LENGTH <= len(password) <= MAX_PASSWORD_LENGTH:
        raise ValueError(
            f"password has {len(password)} characters; between {MIN_PASSWORD_LENGTH} and "
            f"{MAX_PASSWORD_LENGTH} are allowed"
        )


def hash_password(password: str) -> str:
    """The argon2id hash of ``password`` (a PHC string with its own salt and parameters)."""
    check_password_policy(password)
    return _HASHER.hash(password)


def verify_password(password_hash: str | None, password: str) -> bool:
    """True when ``password`` matches ``password_hash``; a missing hash still costs one verify."""
    if len(password) > MAX_PASSWORD_LENGTH:
        return False
    try:
        matched = _HASHER.verify(password_hash or _dummy_hash(), password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False
    return matched and password_hash is not None


def needs_rehash(password_hash: str) -> bool:
    """True when the hash was made with weaker parameters than the current ones."""
    return _HASHER.check_needs_rehash(password_hash)
