"""The few ASGI pieces the lanes in front of the middleware stack share.

``service.web.participant_lane`` and ``service.web.classify_lane`` answer their common cases
before FastAPI's middleware stack and hand everything else on to it, with the body they already
read given back (``replay``).
"""

from __future__ import annotations

import gzip
from typing import Any

from starlette.types import Message, Receive, Scope, Send

__all__ = [
    "GZIP_LEVEL",
    "GZIP_MINIMUM_BYTES",
    "LeanJSONResponse",
    "json_answer",
    "read_body",
    "replay",
    "request_headers",
]

# The app's gzip middleware (``create_app``): bodies of at least this many bytes are compressed
# at this level for a client that accepts gzip. A lane's answer does what the middleware would.
GZIP_MINIMUM_BYTES = 1024
GZIP_LEVEL = 6


class LeanJSONResponse:
    """A JSON answer sent as two ASGI messages: what Starlette's Response sends, without its
    header machinery (content-type and content-length, as it sets them)."""

    __slots__ = ("body", "extra_headers", "status")

    def __init__(
        self, status: int, body: str | bytes, extra_headers: tuple[tuple[bytes, bytes], ...] = ()
    ) -> None:
        self.status = status
        self.body = body.encode() if isinstance(body, str) else body
        self.extra_headers = extra_headers

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await send({
            "type": "http.response.start",
            "status": self.status,
            "headers": [(b"content-length", b"%d" % len(self.body)),
                        (b"content-type", b"application/json"), *self.extra_headers],
        })
        await send({"type": "http.response.body", "body": self.body})


def json_answer(status: int, body: bytes, accept_encoding: bytes) -> LeanJSONResponse:
    """``body`` as the gzip middleware would send it: as it is when short, else with ``Vary:
    Accept-Encoding``, and compressed for a client that accepts gzip."""
    if len(body) < GZIP_MINIMUM_BYTES:
        return LeanJSONResponse(status, body)
    vary = (b"vary", b"Accept-Encoding")
    if b"gzip" not in accept_encoding:
        return LeanJSONResponse(status, body, (vary,))
    compressed = gzip.compress(body, compresslevel=GZIP_LEVEL)
    return LeanJSONResponse(status, compressed, ((b"content-encoding", b"gzip"), vary))


def request_headers(scope: Scope) -> dict[bytes, bytes]:
    """The request's headers by name. ASGI names are lower case; the first of a repeated header
    is enough for what the lanes read."""
    found: dict[bytes, bytes] = {}
    for name, value in scope["headers"]:
        found.setdefault(name, value)
    return found


async def read_body(receive: Receive) -> bytes | None:
    """The whole request body, or None when the client disconnected first."""
    chunks: list[bytes] = []
    while True:
        message = await receive()
        if message["type"] != "http.request":
            return None
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            return b"".join(chunks)


def replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that gives ``body`` once, then whatever the connection sends next."""
    sent = False

    async def replayed() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            message: dict[str, Any] = {"type": "http.request", "body": body, "more_body": False}
            return message
        return await receive()

    return replayed
