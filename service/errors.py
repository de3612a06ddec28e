"""The project's expected errors, each with its HTTP meaning.

Use cases raise these; the web shell maps them to responses in one handler module, and the CLI
prints their message and exits non-zero. No web import here.
"""

from __future__ import annotations

__all__ = [
    "BadRequest",
    "Conflict",
    "DemeanorError",
    "Forbidden",
    "Gone",
    "NotFound",
    "ServiceUnavailable",
    "Unauthorized",
    "Unprocessable",
]


class DemeanorError(Exception):
    """Base of the expected errors; ``status_code`` is its HTTP meaning."""

    status_code = 500

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class BadRequest(DemeanorError):
    status_code = 400


class Unauthorized(DemeanorError):
    status_code = 401


class Forbidden(DemeanorError):
    status_code = 403


class NotFound(DemeanorError):
    status_code = 404


class Conflict(DemeanorError):
    status_code = 409


class Unprocessable(DemeanorError):
    """A payload that parsed but breaks a rule known only to the use case (e.g. item names)."""

    status_code = 422


class Gone(DemeanorError):
    status_code = 410


class ServiceUnavailable(DemeanorError):
    status_code = 503
