"""Every error answer has one shape: ``{"detail": "<text>"}`` (INTERFACES.md).

* Expected errors (``service.errors``) keep their hand-written text and status code.
* Validation errors become ``"<field path>: <reason>"``, several joined by ``"; "``. The
  submitted value is never echoed back (a 10 000-character id would come back whole).
* A body that is not JSON, or not UTF-8, is a 422 naming ``body``.
* A ``DataError`` from the database (PostgreSQL's "integer out of range", "cannot contain NUL",
  ...) is a 422 instead of a 500: a safety net behind the schemas' own checks.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from sqlalchemy.exc import DataError
from starlette.exceptions import HTTPException

from service.errors import DemeanorError

__all__ = ["format_validation_errors", "install_error_handlers"]

_log = logging.getLogger(__name__)

# FastAPI's own text when reading the body fails for another reason than JSON syntax (for
# instance bytes that are not UTF-8); matched to answer 422 naming the body instead.
_FASTAPI_BODY_PARSE_DETAIL = "There was an error parsing the body"


async def _demeanor_error(_request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, DemeanorError):  # registered for DemeanorError only
        raise exc
    return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail})


def _field_path(loc: Sequence[Any]) -> str:
    parts: list[str] = []
    for part in loc:
        if isinstance(part, int) and parts:
            parts[-1] += f"[{part}]"
        else:
            parts.append(str(part))
    return ".".join(parts) or "request"


def _reason(error: Mapping[str, Any]) -> str:
    kind = error.get("type", "")
    if kind == "json_invalid":
        context = error.get("ctx") or {}
        problem = context.get("error", "malformed")
        return f"is not valid JSON ({problem})"
    message = str(error.get("msg", "is not valid"))
    # pydantic prefixes our validators' ValueError text; the text already says what is wrong.
    for prefix in ("Value error, ", "Assertion failed, "):
        if message.startswith(prefix):
            return message[len(prefix):]
    return message


def format_validation_errors(errors: Sequence[Mapping[str, Any]]) -> str:
    """``"body.worker_id: String should have at most 200 characters; query.level: ..."``.

    Only each error's location and message are used, never its ``input``.
    """
    lines: list[str] = []
    for error in errors:
        loc = list(error.get("loc", ()))
        if error.get("type") == "json_invalid":
            loc = loc[:1]  # ("body", <character position>): the position is in the reason
        line = f"{_field_path(loc)}: {_reason(error)}"
        if line not in lines:
            lines.append(line)
    return "; ".join(lines) or "request: is not valid"


async def _validation_error(_request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, RequestValidationError):
        raise exc
    return JSONResponse(
        status_code=422, content={"detail": format_validation_errors(exc.errors())}
    )


async def _http_error(request: Request, exc: Exception) -> Response:
    if not isinstance(exc, HTTPException):
        raise exc
    if exc.status_code == 400 and exc.detail == _FASTAPI_BODY_PARSE_DETAIL:
        cause = exc.__cause__
        if isinstance(cause, UnicodeDecodeError):
            reason = (
                f"is not valid UTF-8 (byte 0x{cause.object[cause.start]:02x} at position "
                f"{cause.start}); send the JSON encoded as UTF-8"
            )
        else:
            reason = "could not be read as JSON"
        return JSONResponse(status_code=422, content={"detail": f"body: {reason}"})
    return await http_exception_handler(request, exc)


async def _data_error(request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, DataError):
        raise exc
    # The database's message may quote the value; only its kind goes to the log, none to the
    # client beyond the general reason.
    _log.warning(
        "database refused a value on %s %s: %s",
        request.method, request.url.path, type(exc.orig).__name__,
    )
    return JSONResponse(
        status_code=422,
        content={
            "detail": (
                "request: holds a value the database cannot store or compare (for instance a "
                "NUL character in text, or a number outside the 32-bit integer range)"
            )
        },
    )


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(DemeanorError, _demeanor_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(HTTPException, _http_error)
    app.add_exception_handler(DataError, _data_error)
