"""Request body limits answered as JSON: ``413 {"detail": "request body is larger than ..."}``.

Starlette's limiter (behind ``FastAPI(max_body_size=...)``) answers plain text when the client
declares a Content-Length, bypassing the error handlers. This middleware refuses a declared
length over the limit before the app runs, and counts streamed bytes for bodies without one.
Routes may have a smaller limit than the app (``overrides``: a route list and its limit),
matched with the routes' own path patterns so the limit follows the router.
"""

from __future__ import annotations

from collections.abc import Sequence

from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["BodyLimitMiddleware", "BodyTooLarge", "too_large_detail"]


def too_large_detail(limit: int) -> str:
    return f"request body is larger than the limit of {limit} bytes"


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` once the streamed body passes the limit.

    An ``HTTPException``, so FastAPI's body reading re-raises it as it is and the error
    handlers answer ``{"detail": ...}`` with 413.
    """

    def __init__(self, limit: int) -> None:
        super().__init__(status_code=413, detail=too_large_detail(limit))
        self.limit = limit


class BodyLimitMiddleware:
    def __init__(
        self,
        app: ASGIApp,
        *,
        max_body_size: int,
        overrides: Sequence[tuple[Sequence[BaseRoute], int]] = (),
    ) -> None:
        self.app = app
        self.max_body_size = max_body_size
        self.overrides = [(list(routes), limit) for routes, limit in overrides]

    def _limit(self, scope: Scope) -> int:
        for routes, limit in self.overrides:
            for route in routes:
                match, _child = route.matches(scope)
                if match is not Match.NONE:
                    return min(limit, self.max_body_size)
        return self.max_body_size

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self._limit(scope)
        declared = Headers(scope=scope).get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await _refuse(limit, scope, receive, send)
            return
        received = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:
            # Normally answered by the error handlers; this catches a route that read the body
            # outside them (a streaming reader, a middleware).
            if started:
                raise
            await _refuse(limit, scope, receive, send)


async def _refuse(limit: int, scope: Scope, receive: Receive, send: Send) -> None:
    response = JSONResponse(
        {"detail": too_large_detail(limit)}, status_code=413, headers={"Connection": "close"}
    )
    await response(scope, receive, send)
