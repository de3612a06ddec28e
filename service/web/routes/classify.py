"""POST /classify (and /api/v1/classify): the dominance level of a gait with the active model.

The JSON body is read as bytes and parsed with orjson straight into numpy
(``service.modeling.gait_payload``): validating ~14,000 floats through pydantic per element
would cost more than the classification. A binary body (``application/x-npy``: one ``.npy``
array, ``fps`` and ``units`` in the query) is read in place by ``service.modeling.npy_payload``
and answers exactly what the same gait sent as JSON answers. The OpenAPI page still documents
the bodies (``openapi_extra``). A multipart upload of motion files (BVH, or joint arrays) goes
through the same importer as ``demeanor import``.

``POST /api/v1/echo-size`` (``benchmark_router``) reads the body and answers its length: the
benchmark floor that ``benchmarks/classify.py`` compares /classify against (same server, same
body). It is mounted only when ``DEMEANOR_BENCHMARK_ROUTES=true`` (the benchmark sets it for
its server), so a production server does not read bodies for nothing.
"""

from __future__ import annotations

import tempfile
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import orjson
from fastapi import APIRouter, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from service.core.gait import Gait, GaitValidationError
from service.errors import Unprocessable
from service.modeling.gait_minimum import CLASSIFY_MINIMUM
from service.modeling.gait_payload import MAX_BATCH, GaitPayloadError, parse_classify_body
from service.modeling.npy_payload import NPY_CONTENT_TYPE, gait_from_npy, query_fields
from service.modeling.serving import NO_MODEL_DETAIL, ActiveModelCache, LoadedModel
from service.modeling.warmup import start_warm_up
from service.web.schemas.classify import (
    CLASSIFY_QUERY_PARAMETERS,
    CLASSIFY_REQUEST_BODY,
    ClassifyAnswer,
    ClassifyBatchAnswer,
    EchoSizeAnswer,
)

__all__ = [
    "INLINE_BODY_BYTES",
    "UPLOAD_SUFFIXES",
    "app_model_cache",
    "benchmark_router",
    "classify_json_body",
    "classify_npy_body",
    "model_cache",
    "router",
]


@asynccontextmanager
async def _warm_up_kernels(app: Any) -> AsyncIterator[None]:
    """At app start, load the numba kernels of /classify in a background thread, so that the
    first request does not pay seconds for them and the server answers meanwhile."""
    start_warm_up()
    yield


router = APIRouter(tags=["classify"], lifespan=_warm_up_kernels)
# Mounted by create_app only with Settings.benchmark_routes (DEMEANOR_BENCHMARK_ROUTES=true).
benchmark_router = APIRouter(tags=["benchmark"])

UPLOAD_SUFFIXES = (".bvh", ".npy", ".json", ".csv")
# Bodies up to this size are parsed and classified on the event loop (about a millisecond for
# a 300-frame gait): a hop to the thread pool would cost more than it frees, since orjson and
# the feature code hold the GIL anyway. Larger bodies (and BVH uploads) go to the thread pool
# so that one big request cannot stall the other connections.
INLINE_BODY_BYTES = 512 * 1024
_DEFAULT_REFRESH_S = 1.0
_cache_lock = threading.Lock()


def model_cache(request: Request) -> ActiveModelCache:
    """The app's served-model cache, created on first use (it needs the lifespan's sessions)."""
    return app_model_cache(request.app)


def app_model_cache(app: Any) -> ActiveModelCache:
    """``model_cache`` of an app (``scope["app"]`` in front of the middleware stack)."""
    state = app.state
    cache: ActiveModelCache | None = getattr(state, "model_cache", None)
    if cache is None:
        with _cache_lock:
            cache = getattr(state, "model_cache", None)
            if cache is None:
                refresh_s = getattr(state.settings, "model_refresh_s", _DEFAULT_REFRESH_S)
                cache = ActiveModelCache(state.sessionmaker, refresh_s=refresh_s)
                state.model_cache = cache
    return cache


def _json(content: Any, status_code: int = 200) -> Response:
    return Response(orjson.dumps(content), status_code=status_code, media_type="application/json")


def classify_json_body(model: LoadedModel, body: bytes) -> Any:
    """The answer to a JSON body (one gait or a batch); ``Unprocessable`` names what is wrong."""
    try:
        parsed = parse_classify_body(body)
    except GaitPayloadError as exc:
        raise Unprocessable(str(exc)) from exc
    answers = model.classify(parsed.gaits)
    if not parsed.batch:
        return answers[0]
    for answer, gait_id in zip(answers, parsed.ids, strict=True):
        if gait_id is not None:
            answer["id"] = gait_id
    return {"results": answers, "model": model.info()}


def classify_npy_body(model: LoadedModel, body: bytes, raw_query: bytes) -> Any:
    """The answer to a ``.npy`` body with its query (``fps``, ``units``); ``Unprocessable``
    names what is wrong."""
    query, repeated = query_fields(raw_query)
    try:
        gait = gait_from_npy(body, query, repeated)
    except GaitPayloadError as exc:
        raise Unprocessable(str(exc)) from exc
    return model.classify([gait])[0]


def _load_upload(name: str, data: bytes, skeleton: str, units: str) -> Gait:
    from service.core.gait.loading import load_gait

    suffix = Path(name).suffix.lower()
    if suffix not in UPLOAD_SUFFIXES:
        raise Unprocessable(
            f"file {name!r} has the suffix {suffix or '(none)'!r}; allowed: {list(UPLOAD_SUFFIXES)}"
        )
    with tempfile.TemporaryDirectory(prefix="demeanor-upload-") as folder:
        path = Path(folder) / f"upload{suffix}"
        path.write_bytes(data)
        try:
            # The importer reads a numeric string as metres per unit, a name as a unit.
            return load_gait(path, skeleton=skeleton, units=units)
        except (GaitValidationError, ValueError, KeyError) as exc:
            raise Unprocessable(f"file {name!r}: {_without_path(str(exc), path)}") from exc


def _without_path(message: str, path: Path) -> str:
    """The importer's message about the temporary copy, told of the client's file instead:
    the server's temporary folder is none of the client's business."""
    message = message.replace(f"{path}: ", "", 1)
    for location in (str(path), str(path.parent)):
        message = message.replace(location, "the upload")
    return message


async def _classify_multipart(request: Request, model: LoadedModel) -> Any:
    form = await request.form(max_files=MAX_BATCH)
    try:
        uploads = [item for item in form.getlist("file") if isinstance(item, UploadFile)]
        if not uploads:
            fields = sorted(set(form.keys()))
            raise Unprocessable(
                f"the multipart body has no file field 'file' (fields received: {fields}); "
                f"attach one or more motion files ({', '.join(UPLOAD_SUFFIXES)}) as 'file'"
            )
        skeleton = str(form.get("skeleton") or "auto")
        units = str(form.get("units") or "auto")
        files = [(upload.filename or "upload", await upload.read()) for upload in uploads]
    finally:
        await form.close()

    def work() -> Any:
        gaits = [_load_upload(name, data, skeleton, units) for name, data in files]
        for (name, _), gait in zip(files, gaits, strict=True):
            CLASSIFY_MINIMUM.check(gait.n_frames, gait.fps, what=f"file {name!r}")
        answers = model.classify(gaits)
        for answer, (name, _) in zip(answers, files, strict=True):
            answer["file"] = name
        if len(answers) == 1:
            return answers[0]
        return {"results": answers, "model": model.info()}

    return await run_in_threadpool(work)


_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "model": ClassifyAnswer | ClassifyBatchAnswer,
        "description": "The level of the gait; a batch or several files answer `results`",
    },
    413: {"description": "The body is over the size limit (`DEMEANOR_MAX_BODY_BYTES`)"},
    422: {
        "description": "A malformed gait, or one too short to classify (it needs "
        f"{CLASSIFY_MINIMUM.describe()}); `detail` names the field and the reason"
    },
    503: {"description": f'No model is active: `{{"detail": "{NO_MODEL_DETAIL}"}}`'},
}


async def classify(request: Request) -> Response:
    """Predict the dominance level of a gait (or a batch, or uploaded motion files).

    JSON: `{"fps": number > 0, "joints": [[[x, y, z] x 16] x T]}` in the canonical joint order,
    metres, y up, at least 4 frames and 0.5 s (`CLASSIFY_MINIMUM`); optional `joint_names`
    (the 16 names in the order of the columns sent) and `units` (`m`, `cm`, `mm`, `in` or
    metres per unit). A batch is `{"gaits": [gait, ...]}`.
    Binary: `Content-Type: application/x-npy`, the body one `.npy` file (`numpy.save`) of a
    (T, 16, 3) float32 or float64 array, with `?fps=...` (required) and `&units=...` in the
    query; the same answer as the same gait in JSON.
    Multipart: one or more `file` fields (BVH, .npy, .json, .csv) with optional `skeleton`
    and `units` fields, read by the same importer as `demeanor import`.
    """
    cache = model_cache(request)
    # The pointer query runs at most every model_refresh_s; only then is the pool needed.
    model = cache.cached()
    if model is None:
        model = await run_in_threadpool(cache.get)
    content_type = request.headers.get("content-type", "")
    if content_type.startswith("multipart/form-data"):
        return _json(await _classify_multipart(request, model))
    body = await request.body()
    if content_type.startswith(NPY_CONTENT_TYPE):
        query = request.scope.get("query_string", b"")
        if len(body) <= INLINE_BODY_BYTES:
            return _json(classify_npy_body(model, body, query))
        return _json(await run_in_threadpool(classify_npy_body, model, body, query))
    if len(body) <= INLINE_BODY_BYTES:
        return _json(classify_json_body(model, body))
    return _json(await run_in_threadpool(classify_json_body, model, body))


for _path in ("/classify", "/api/v1/classify"):
    router.add_api_route(
        _path,
        classify,
        methods=["POST"],
        summary="Classify the dominance of a gait",
        openapi_extra={
            "requestBody": CLASSIFY_REQUEST_BODY,
            "parameters": CLASSIFY_QUERY_PARAMETERS,
        },
        responses=_RESPONSES,
        response_class=Response,
        operation_id="classify" if _path == "/classify" else "classify_v1",
    )


@benchmark_router.post(
    "/api/v1/echo-size",
    summary="Read the body and answer its length (the benchmark floor; benchmark servers only)",
    response_model=EchoSizeAnswer,
    openapi_extra={
        "requestBody": {
            "required": False,
            "content": {"application/octet-stream": {"schema": {"type": "string"}}},
        }
    },
)
async def echo_size(request: Request) -> Response:
    """Read the whole body and answer `{"bytes": n}`.

    The cheapest route that receives what /classify receives: `benchmarks/classify.py` measures
    /classify against it on the same server in the same run.
    """
    body = await request.body()
    return _json({"bytes": len(body)})
