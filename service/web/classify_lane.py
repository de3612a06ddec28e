"""The classify lane: ``POST /classify``'s common case answered in front of the middleware stack.

/classify's own work for a 300-frame gait sent as ``.npy`` is about 0.1 ms of CPU in a warm
process, and FastAPI's middleware stack (errors, telemetry, body limit, gzip, sessions), its
router and its request wrapper cost a request more than that: through them the request took
0.59 ms of server CPU, in front of them 0.30 ms (``benchmarks/classify.py --compare-with``,
BENCHMARKS.md). For the common case, this ASGI app calls the route's own functions
(``classify_npy_body``, ``classify_json_body``) on the event loop, as the route does for bodies
this small, and sends their answer:

* ``POST /classify`` or ``/api/v1/classify``;
* a ``.npy`` body (``application/x-npy``) or a JSON body (``application/json``), one gait or a
  batch, with a declared length up to the route's inline limit (and the body limit);
* a model already in this process' cache.

Everything else (multipart uploads, other or missing content types, a body without a declared
length or over the limit, no model cached yet, and every error, a malformed gait's 422
included) goes to the route unchanged, with the body this lane read handed on: the route stays
the reference and the only source of error answers, and with ``DEMEANOR_CLASSIFY_LANE=false``
it serves everything (tests compare the two paths' answers).
"""

from __future__ import annotations

import logging

import orjson
from starlette.types import ASGIApp, Receive, Scope, Send

from service.errors import DemeanorError
from service.modeling.npy_payload import NPY_CONTENT_TYPE
from service.web.asgi_parts import json_answer, read_body, replay, request_headers
from service.web.routes.classify import (
    INLINE_BODY_BYTES,
    app_model_cache,
    classify_json_body,
    classify_npy_body,
)

__all__ = ["CLASSIFY_PATHS", "ClassifyLane"]

_log = logging.getLogger(__name__)
CLASSIFY_PATHS = frozenset({"/classify", "/api/v1/classify"})
_NPY = NPY_CONTENT_TYPE.encode()
_JSON = b"application/json"


class ClassifyLane:
    """In front of ``app``: /classify's common case (module docstring); the rest goes to ``app``.

    ``served`` and ``handed_on`` count the lane's requests, for tests and for a look at a
    running server.
    """

    def __init__(self, app: ASGIApp, *, max_body_bytes: int) -> None:
        self.app = app
        self.limit = min(max_body_bytes, INLINE_BODY_BYTES)
        self.served = 0
        self.handed_on = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["path"] not in CLASSIFY_PATHS
            or scope["method"] != "POST"
        ):
            await self.app(scope, receive, send)
            return
        headers = request_headers(scope)
        content_type = headers.get(b"content-type", b"")
        is_npy = content_type.startswith(_NPY)
        declared = headers.get(b"content-length", b"")
        model = (
            app_model_cache(scope["app"]).cached()  # None: the route loads it, off the loop
            if (is_npy or content_type.startswith(_JSON))
            and declared.isdigit()
            and int(declared) <= self.limit
            else None
        )
        if model is None:
            self.handed_on += 1
            await self.app(scope, receive, send)
            return
        body = await read_body(receive)
        if body is None:  # the client is gone: the route meets the same disconnect
            await self.app(scope, receive, send)
            return
        try:
            if is_npy:
                content = classify_npy_body(model, body, scope.get("query_string", b""))
            else:
                content = classify_json_body(model, body)
        except DemeanorError:  # the client's fault: the route answers it, with its message
            content = None
        except Exception:  # a bug, not a request's fault: the reference path still answers
            _log.exception("classify lane failed on %s; handed on", scope["path"])
            content = None
        if content is None:
            self.handed_on += 1
            await self.app(scope, replay(body, receive), send)
            return
        self.served += 1
        answer = json_answer(200, orjson.dumps(content), headers.get(b"accept-encoding", b""))
        await answer(scope, receive, send)
