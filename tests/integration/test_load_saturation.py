"""128 participants at once against a real uvicorn server: no 500, every acknowledged answer once.

The whole stack on loopback (uvicorn in a thread, the request-scoped session and its cap, the
pool, SQLite's write lock or PostgreSQL's row locks). Every participant signs up, answers each of
its trials (the first one twice, as a page retrying after a lost acknowledgement would) and
completes, all 128 at once. A saturated server may answer 503 with Retry-After (the client then
retries, as study.js does); any other 5xx fails the test. Afterwards the database must hold
exactly the acknowledged answers, one per trial, with the acknowledged ratings.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from sqlalchemy import select

from service.commands.serve import KEEP_ALIVE_S
from service.config import Settings
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.study import Answer, Participant, Study
from service.web.app import create_app

CONCURRENCY = 128
MAX_ATTEMPTS = 20


class _Server:
    def __init__(self, database_url: str, data_dir: Path) -> None:
        app = create_app(
            Settings(database_url=database_url, embedded_worker=False, data_dir=data_dir)
        )
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            self.port = int(probe.getsockname()[1])
        self.server = uvicorn.Server(
            # The keep-alive of `demeanor serve`: with uvicorn's 5 s, equal to httpx's idle
            # expiry, a slow run raced closing connections against their reuse (ReadError).
            uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",
                           access_log=False, backlog=CONCURRENCY * 2,
                           timeout_keep_alive=KEEP_ALIVE_S)
        )
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> _Server:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                pytest.fail("uvicorn did not start within 30 s")
            time.sleep(0.05)
        return self

    def __exit__(self, *_exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


async def _crowd(base: str, slug: str) -> dict[str, Any]:
    statuses: Counter[int] = Counter()
    retry_after_missing = 0
    acknowledged: dict[tuple[str, int], dict[str, int]] = {}
    completed = 0
    limits = httpx.Limits(max_connections=CONCURRENCY, max_keepalive_connections=CONCURRENCY)

    async with httpx.AsyncClient(base_url=base, timeout=60, limits=limits) as client:

        async def call(method: str, url: str, body: dict[str, Any]) -> httpx.Response:
            nonlocal retry_after_missing
            for _attempt in range(MAX_ATTEMPTS):
                response = await client.request(method, url, json=body)
                statuses[response.status_code] += 1
                if response.status_code != 503:
                    return response
                if "retry-after" not in response.headers:
                    retry_after_missing += 1
                await asyncio.sleep(float(response.headers.get("retry-after", "1")))
            return response

        async def participant(i: int) -> None:
            nonlocal completed
            worker = f"load-{i}"
            signed = await call("POST", f"/api/v1/studies/{slug}/sessions",
                                {"platform": "prolific", "worker_id": worker})
            if signed.status_code != 201:
                return
            session = signed.json()
            token = session["token"]
            for n, trial in enumerate(session["trials"]):
                ratings = {str(item["name"]): 1 + (i + n) % 5 for item in trial["items"]}
                url = f"/api/v1/sessions/{token}/trials/{trial['id']}/response"
                body = {"ratings": ratings, "watched_ms": 1000}
                for repeat in range(2 if n == 0 else 1):
                    answered = await call("POST", url, body)
                    expected = 201 if repeat == 0 else 200
                    if answered.status_code == expected:
                        acknowledged[(worker, int(trial["id"]))] = ratings
            done = await call("POST", f"/api/v1/sessions/{token}/complete", {})
            completed += done.status_code == 200

        await asyncio.gather(*(participant(i) for i in range(CONCURRENCY)))
    return {
        "statuses": statuses,
        "acknowledged": acknowledged,
        "completed": completed,
        "retry_after_missing": retry_after_missing,
    }


def test_128_concurrent_participants_get_no_500_and_every_answer_is_stored_once(
    migrated_url: str, study_factory: Callable[..., str], tmp_path: Path
) -> None:
    engine = make_engine(migrated_url)
    factory = make_sessionmaker(engine)
    try:
        slug = study_factory(factory, "load", datasets=(("A", 24, 3), ("B", 12, 2)),
                             n_frames=20)
        with _Server(migrated_url, tmp_path) as server:
            result = asyncio.run(_crowd(f"http://127.0.0.1:{server.port}", slug))

        statuses: Counter[int] = result["statuses"]
        server_errors = {s: n for s, n in statuses.items() if s >= 500 and s != 503}
        assert server_errors == {}, f"statuses {dict(statuses)}"
        assert result["retry_after_missing"] == 0
        # Every status is one the participant API documents for this traffic.
        assert set(statuses) <= {200, 201, 503}, f"statuses {dict(statuses)}"
        assert result["completed"] == CONCURRENCY

        with session_scope(factory, write=False) as session:
            rows = session.execute(
                select(Participant.worker_id, Answer.trial_id, Answer.ratings)
                .join(Participant, Participant.id == Answer.participant_id)
                .join(Study, Study.id == Participant.study_id)
                .where(Study.slug == slug)
            ).all()
        stored = {(worker, int(trial)): dict(ratings) for worker, trial, ratings in rows}
        assert len(rows) == len(stored), "a trial holds more than one answer"
        assert stored == result["acknowledged"]
    finally:
        engine.dispose()
