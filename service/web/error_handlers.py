"""Expected errors (``service.errors``) become ``{"detail": ...}`` with their status code."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from service.errors import DemeanorError

__all__ = ["install_error_handlers"]


async def _demeanor_error(_request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, DemeanorError):  # registered for DemeanorError only
        raise exc
    return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail})


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(DemeanorError, _demeanor_error)
