"""Two app processes on one PostgreSQL under a crowd; one is SIGKILLed mid-run.

Whatever the crowd was told was stored (201/200) must be in the database exactly once, and the
surviving process keeps serving.
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import func, select

from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.study import Answer, Participant
from service.simulation.crowd import CrowdConfig, run_crowd
from service.simulation.local_server import LocalServer

pytestmark = pytest.mark.slow

KILL_AFTER_ANSWERS = 12  # of about 170: the kill lands early in the run, never after it


def _kill_once_answers_are_stored(
    server: LocalServer, database_url: str, stop: threading.Event
) -> None:
    """SIGKILL ``server`` once the crowd has stored a few answers.

    The kill waits on progress, not on a timer: a fast machine can finish the whole crowd before
    a fixed delay, and then nothing was killed mid-run.
    """
    engine = make_engine(database_url)
    sessions = make_sessionmaker(engine)
    try:
        deadline = time.monotonic() + 60.0
        while not stop.is_set() and time.monotonic() < deadline:
            with session_scope(sessions, write=False) as session:
                if (session.scalar(select(func.count(Answer.id))) or 0) >= KILL_AFTER_ANSWERS:
                    server.kill()
                    return
            stop.wait(0.01)
    finally:
        engine.dispose()


@pytest.mark.only_database("postgres")  # several app processes on one database
def test_a_killed_process_loses_no_acknowledged_answer(
    fresh_database_url: str, tmp_path: Path
) -> None:
    env = {"DEMEANOR_EMBEDDED_WORKER": "false"}
    with LocalServer(fresh_database_url, tmp_path / "a", extra_env=env) as first, \
            LocalServer(fresh_database_url, tmp_path / "b", extra_env=env) as second:
        config = CrowdConfig(urls=(first.url, second.url), study="demo", participants=24,
                             concurrency=6, seed=5, timeout_s=10.0)
        stop = threading.Event()
        killer = threading.Thread(
            target=_kill_once_answers_are_stored, args=(second, fresh_database_url, stop)
        )
        killer.start()
        try:
            report = asyncio.run(run_crowd(config))
        finally:
            stop.set()
            killer.join()
        assert second.process is not None and second.process.poll() is not None
        assert report.failed > 0  # the killed process's participants did notice
        # Participants on the surviving process all finished.
        assert report.sessions_completed >= 12
        assert report.answers_acknowledged > 0

    engine = make_engine(fresh_database_url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            rows = session.execute(
                select(Participant.worker_id, Answer.trial_id, Answer.ratings)
                .join(Participant, Participant.id == Answer.participant_id)
                .where(Participant.worker_id.like(f"sim-{config.run_id}-%"))
            ).all()
            n_answers = session.scalar(select(func.count(Answer.id)))
    finally:
        engine.dispose()
    stored = {(worker, trial): dict(ratings) for worker, trial, ratings in rows}
    assert len(stored) == len(rows) == n_answers  # nothing twice
    # Every acknowledged answer is there with exactly the acknowledged ratings. An answer the
    # killed process stored but never confirmed may be there too: it was not acknowledged.
    assert {k: stored.get(k) for k in report.acknowledged} == report.acknowledged
    assert len(stored) - len(report.acknowledged) <= config.concurrency
