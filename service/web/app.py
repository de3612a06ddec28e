"""The FastAPI application factory.

Nothing is built at import time: ``create_app(settings)`` returns an app whose lifespan creates
the engine and session factory and puts them, with the settings, on ``app.state``.
"""

from __future__ import annotations

import gc
import logging
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from starlette.middleware.gzip import GZipMiddleware
from starlette.types import ASGIApp

from service.config import Settings, get_settings
from service.db.engine import make_engine, make_sessionmaker
from service.jobs.embedded import start_jobs
from service.studies.stimuli import warm_cache
from service.web.asgi_parts import GZIP_LEVEL, GZIP_MINIMUM_BYTES
from service.web.auth import bootstrap_admin, install_sessions
from service.web.body_limit import BodyLimitMiddleware
from service.web.classify_lane import ClassifyLane
from service.web.deps import engine_pool_options
from service.web.error_handlers import install_error_handlers
from service.web.participant_lane import LaneDatabase, ParticipantLane

__all__ = ["create_app"]

_log = logging.getLogger(__name__)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the web application for ``settings`` (the environment's when omitted)."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Enough connections for every request that may hold a session at once.
        engine = make_engine(settings.database_url, sqlite_synchronous=settings.sqlite_synchronous,
                             **engine_pool_options())
        app.state.engine = engine
        app.state.sessionmaker = make_sessionmaker(engine)
        bootstrap_admin(app.state.sessionmaker, settings)
        if settings.participant_lane:
            app.state.participant_lane = LaneDatabase(engine)
        jobs = start_jobs(app.state, settings)  # the job system, and its embedded worker
        warming = _Warming(app.state.sessionmaker) if settings.warm_stimuli else None
        app.state.stimulus_warming = warming
        # What start-up built (modules, metadata, compiled statements) lives as long as the
        # process: kept out of the collector's full passes, which walked all of it on every
        # one and stalled the event loop for 100-200 ms under load.
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            gc.unfreeze()  # a process that builds several apps (the tests) gets them back
            if warming is not None:
                warming.stop()
            jobs.stop()
            lane = getattr(app.state, "participant_lane", None)
            if lane is not None:
                await lane.aclose()
            engine.dispose()

    app = _DemeanorApp(
        title="Demeanor",
        summary="Crowdsourced perception studies of gait and a data-driven dominance model.",
        version="0.1.0",
        lifespan=lifespan,
        # /docs is served from vendored files (routes/docs.py); ReDoc exists only on a CDN.
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    install_error_handlers(app)
    install_sessions(app, settings)
    _include_routers(app, settings)
    _install_body_limits(app, settings)
    # Stimulus JSON (up to ~2 MB) shrinks ~4x; answers and acks stay under the minimum.
    app.add_middleware(GZipMiddleware, minimum_size=GZIP_MINIMUM_BYTES, compresslevel=GZIP_LEVEL)
    app.state.lane_max_body_bytes = settings.max_participant_body_bytes
    return app


class _Warming:
    """The background build of the stimulus cache (``stimuli.warm_cache``)."""

    def __init__(self, factory: Any) -> None:
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(factory,),
                                        name="demeanor-warm-stimuli", daemon=True)
        self._thread.start()

    def _run(self, factory: Any) -> None:
        try:
            warm_cache(factory, stop=self._stop)
        except Exception:  # a cold cache only costs the first participants a little time
            _log.warning("warming the stimulus cache failed", exc_info=True)
        finally:
            self.done.set()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


class _DemeanorApp(FastAPI):
    """FastAPI with the participant lane and the classify lane in front of its whole
    middleware stack.

    Starlette sets ``scope["app"]`` and then calls the stack built here: the lanes' common
    cases skip the error, telemetry, body-limit, gzip and session middleware (the lanes catch
    their own errors and need none of them); everything else goes through all of them.
    """

    def build_middleware_stack(self) -> ASGIApp:
        stack: ASGIApp = ParticipantLane(
            super().build_middleware_stack(), max_body_bytes=self.state.lane_max_body_bytes
        )
        settings = self.state.settings
        if settings.classify_lane:
            stack = ClassifyLane(stack, max_body_bytes=settings.max_body_bytes)
        return stack


def _install_body_limits(app: FastAPI, settings: Settings) -> None:
    # Answers are tiny: a small limit on the participant API (413 beyond it) keeps the hot path
    # cheap to abuse; everything else has the app-wide limit. Both answer 413 as JSON.
    from service.web.routes import participant_api

    app.add_middleware(
        BodyLimitMiddleware,
        max_body_size=settings.max_body_bytes,
        overrides=[(participant_api.router.routes, settings.max_participant_body_bytes)],
    )


def _include_routers(app: FastAPI, settings: Settings) -> None:
    # Imported here so importing service.web.app builds nothing and pulls no route module.
    from service.web.routes import (
        admin,
        characters,
        classify,
        docs,
        health,
        pages,
        participant_api,
        stimuli,
    )

    app.include_router(health.router)
    app.include_router(docs.router)
    app.include_router(participant_api.router)  # body limit: _install_body_limits
    app.include_router(stimuli.router)
    app.include_router(admin.router)  # login, landing page, exports (guarded inside, once)
    app.include_router(pages.router)  # participant pages /s/{slug} and /static
    app.include_router(classify.router)  # /classify, /api/v1/classify
    if settings.benchmark_routes:  # the echo-size floor, only for benchmarks/classify.py
        app.include_router(classify.benchmark_router)
    app.include_router(characters.router)  # /api/v1/characters (Algorithm 1)
