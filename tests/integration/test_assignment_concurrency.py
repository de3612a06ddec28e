"""Concurrent sign-ups: no allocation from a stale count, on SQLite and PostgreSQL.

50 threads sign up at once, each in its own unit of work against the real database (SQLite
file in WAL mode, or PostgreSQL with row locks). Afterwards the counters must equal the rating
trials actually stored, counts within each dataset differ by at most one, and nobody got a gait
twice. On PostgreSQL, two separate processes sign up at once as well.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.study import (
    Dataset,
    Participant,
    Stimulus,
    StimulusAllocation,
    Study,
    Trial,
)
from service.studies.sessions import SignUp, start_session

REPO = Path(__file__).resolve().parents[2]


def _check_balance(factory: sessionmaker[Session], slug: str, n_participants: int) -> None:
    with factory() as db:
        study_id = db.scalar(select(Study.id).where(Study.slug == slug))
        participants = db.scalars(
            select(Participant).where(Participant.study_id == study_id)
        ).all()
        assert len(participants) == n_participants
        stimuli = db.scalars(select(Stimulus).where(Stimulus.study_id == study_id)).all()
        allocated = {
            int(stimulus_id): int(n)
            for stimulus_id, n in db.execute(
                select(StimulusAllocation.stimulus_id, StimulusAllocation.n_allocated)
                .where(StimulusAllocation.study_id == study_id)
            )
        }
        rating_trials = db.execute(
            select(Trial.participant_id, Trial.stimulus_id)
            .join(Participant, Participant.id == Trial.participant_id)
            .where(Participant.study_id == study_id, Trial.kind == "rating")
        ).all()
        held = Counter(stimulus_id for _pid, stimulus_id in rating_trials)
        # The counters agree with what is stored: no lost or doubled update.
        assert {s.id: allocated[s.id] for s in stimuli} == {s.id: held[s.id] for s in stimuli}
        per_participant = Counter(pid for pid, _sid in rating_trials)
        pairs = Counter(rating_trials)
        assert max(pairs.values()) == 1  # never the same gait twice to a participant
        datasets = db.scalars(select(Dataset).where(Dataset.study_id == study_id)).all()
        for dataset in datasets:
            counts = [allocated[s.id] for s in stimuli if s.dataset_id == dataset.id]
            assert max(counts) - min(counts) <= 1, (dataset.name, sorted(counts))
        subsets = {d.id: d.subset_size for d in datasets}
        for p in participants:
            assert per_participant[p.id] == subsets[p.dataset_id]


def test_fifty_concurrent_sign_ups_are_balanced(
    migrated_url: str, study_factory: Callable[..., str]
) -> None:
    engine = make_engine(migrated_url, pool_size=10, max_overflow=45)
    factory = make_sessionmaker(engine)
    try:
        slug = study_factory(
            factory, "race", datasets=(("A", 10, 3), ("B", 7, 2)), attention_checks=1
        )
        n = 50
        barrier = threading.Barrier(n)
        errors: list[BaseException] = []

        def sign_up(i: int) -> None:
            try:
                barrier.wait()
                with session_scope(factory) as db:
                    start_session(db, slug, SignUp(platform="prolific", worker_id=f"T{i}"))
            except BaseException as exc:  # collected and reported below
                errors.append(exc)

        threads = [threading.Thread(target=sign_up, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        _check_balance(factory, slug, n)
        with factory() as db:
            loads = {}
            for dataset in db.scalars(
                select(Dataset).join(Study).where(Study.slug == slug)
            ):
                total = db.scalar(
                    select(func.sum(StimulusAllocation.n_allocated))
                    .where(StimulusAllocation.dataset_id == dataset.id)
                )
                n_gaits = db.scalar(
                    select(func.count()).select_from(Stimulus)
                    .where(Stimulus.dataset_id == dataset.id)
                )
                loads[dataset.name] = total / n_gaits
        # Datasets end within one participant's share of each other: 3/10 and 2/7.
        assert abs(loads["A"] - loads["B"]) <= max(3 / 10, 2 / 7) + 1e-9
    finally:
        engine.dispose()


def test_the_same_worker_signing_up_twice_at_once_gets_one_participant(
    migrated_url: str, study_factory: Callable[..., str]
) -> None:
    engine = make_engine(migrated_url)
    factory = make_sessionmaker(engine)
    try:
        slug = study_factory(factory, "double")
        barrier = threading.Barrier(8)
        resumed: list[bool] = []
        errors: list[BaseException] = []

        def sign_up() -> None:
            try:
                barrier.wait()
                with session_scope(factory) as db:
                    view = start_session(db, slug, SignUp(platform="mturk", worker_id="DUP",
                                                          assignment_id="A1"))
                    resumed.append(view.resumed)
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=sign_up) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        assert sorted(resumed) == [False] + [True] * 7
        _check_balance(factory, slug, 1)
    finally:
        engine.dispose()


SIGN_UP_SCRIPT = textwrap.dedent(
    """
    import sys, threading
    from service.db.engine import make_engine, make_sessionmaker, session_scope
    from service.studies.sessions import SignUp, start_session
    url, slug, prefix, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    engine = make_engine(url, pool_size=n, max_overflow=0)
    factory = make_sessionmaker(engine)
    barrier = threading.Barrier(n)
    failures = []
    def go(i):
        try:
            barrier.wait()
            with session_scope(factory) as db:
                start_session(db, slug, SignUp(platform="direct", worker_id=f"{prefix}{i}"))
        except BaseException as exc:
            failures.append(repr(exc))
    threads = [threading.Thread(target=go, args=(i,)) for i in range(n)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    engine.dispose()
    print("\\n".join(failures))
    sys.exit(1 if failures else 0)
    """
)


@pytest.mark.slow
def test_two_processes_signing_up_at_once_stay_balanced(
    migrated_url: str, study_factory: Callable[..., str]
) -> None:
    engine = make_engine(migrated_url)
    factory = make_sessionmaker(engine)
    try:
        slug = study_factory(factory, "procs", datasets=(("A", 9, 4), ("B", 5, 2)))
        processes = [
            subprocess.Popen(
                [sys.executable, "-c", SIGN_UP_SCRIPT, migrated_url, slug, prefix, "15"],
                cwd=REPO,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for prefix in ("P", "Q")
        ]
        for process in processes:
            out, err = process.communicate(timeout=120)
            assert process.returncode == 0, out + err
        _check_balance(factory, slug, 30)
    finally:
        engine.dispose()


def test_fifty_concurrent_http_sign_ups_against_a_real_server(
    migrated_url: str, study_factory: Callable[..., str], tmp_path: Path
) -> None:
    """The whole stack: uvicorn on 127.0.0.1, the request-scoped session, the route."""
    import socket
    import time

    import httpx
    import uvicorn

    from service.config import Settings
    from service.web.app import create_app

    engine = make_engine(migrated_url)
    factory = make_sessionmaker(engine)
    server: uvicorn.Server | None = None
    thread: threading.Thread | None = None
    try:
        slug = study_factory(factory, "http", datasets=(("A", 12, 3), ("B", 6, 2)))
        app = create_app(
            Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
        )
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.05)
        n = 50
        barrier = threading.Barrier(n)
        statuses: list[int] = []
        errors: list[BaseException] = []

        # One client (thread-safe, pooled): building 50 TLS-capable clients costs seconds.
        http = httpx.Client(
            base_url=f"http://127.0.0.1:{port}",
            timeout=60,
            limits=httpx.Limits(max_connections=n, max_keepalive_connections=n),
        )

        def sign_up(i: int) -> None:
            try:
                barrier.wait()
                response = http.post(
                    f"/api/v1/studies/{slug}/sessions",
                    json={"platform": "mturk", "worker_id": f"H{i}", "assignment_id": f"A{i}"},
                )
                statuses.append(response.status_code)
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=sign_up, args=(i,)) for i in range(n)]
        with http:
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        assert errors == []
        assert statuses == [201] * n
        _check_balance(factory, slug, n)
    finally:
        if server is not None:
            server.should_exit = True
        if thread is not None:
            thread.join(timeout=30)
        engine.dispose()
