"""Text that may reach the database: printable only, checked before any query runs.

PostgreSQL refuses a NUL in a text value (a 500 before this check) and SQLite stores it raw
into every export; other C0 controls and DEL have no place in an id or a slug either. The
validators raise ``ValueError`` so pydantic reports the field, and the error handlers turn that
into ``{"detail": "<field path>: <reason>"}``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Path
from pydantic import AfterValidator

__all__ = ["MAX_SLUG_LENGTH", "PrintableText", "Slug", "control_character_reason", "printable"]

MAX_SLUG_LENGTH = 200


def control_character_reason(value: str) -> str | None:
    """``None`` for printable text, else why not (naming the first control character)."""
    for index, char in enumerate(value):
        code = ord(char)
        if code < 32 or code == 127:
            return (
                f"contains the control character U+{code:04X} at position {index}; "
                "only printable text is allowed"
            )
    return None


def printable(value: str) -> str:
    """Pydantic after-validator: ``value`` unchanged, or ``ValueError`` naming the character."""
    reason = control_character_reason(value)
    if reason is not None:
        raise ValueError(reason)
    return value


PrintableText = Annotated[str, AfterValidator(printable)]
# A study slug in a URL path: bounded, printable (checked before the study is looked up).
Slug = Annotated[str, AfterValidator(printable), Path(min_length=1, max_length=MAX_SLUG_LENGTH)]
