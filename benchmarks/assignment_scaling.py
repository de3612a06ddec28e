"""Benchmark: sign-up (balanced allocation under the study lock) as the tables grow.

Allocation reads one counter per gait (``stimulus.n_allocated``), never the participant, trial
or answer rows, so its latency should stay flat as a study collects participants. This script
builds a study shaped like the paper's (CMU 36 gaits / 6, ICT 24 / 6, BML 119 / 12; short clips,
the frames do not matter here) and, for each target size, grows the study to that many
participants (each answering all trials), then times ``--probe`` further sign-ups and answers
(one unit of work each, sequential, ``time.perf_counter``).

Run from the repository root: ``.venv/bin/python benchmarks/assignment_scaling.py
[--database sqlite|postgres|both] [--sizes 0 300 1500] [--probe 50]``. PostgreSQL is the
tests' local server (``DEMEANOR_TEST_POSTGRES_URL``, default 127.0.0.1:5432; a scratch database
is created and dropped, ``scratch_postgres``). The last line printed is one JSON object with
every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import secrets
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from scratch_postgres import scratch_database, sqlalchemy_url  # (beside this)

from service.core.gait.synth import random_walker_params, synthesize_walk
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.migrate import migrate
from service.demo import DEMO_DATASETS
from service.studies import sessions
from service.studies.setup import DatasetSpec, add_gaits, create_study

ANSWER = {"submissive": 3, "withdrawn": 2, "dominant": 4, "confident": 4}


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def _build_study(factory: Any, slug: str) -> None:
    rng = np.random.default_rng(0)
    with session_scope(factory) as db:
        create_study(
            db, slug=slug, title="scaling", status="open",
            datasets=[DatasetSpec(name, k) for name, _n, k in DEMO_DATASETS],
        )
        for name, n, k in DEMO_DATASETS:
            gaits = [
                (f"{name}_{i}", synthesize_walk(random_walker_params(rng), n_frames=30))
                for i in range(n)
            ]
            add_gaits(db, slug, name, gaits, subset_size=k)


def _participant(factory: Any, slug: str, worker: str) -> tuple[float, list[float]]:
    """One sign-up and all its answers; returns their latencies in milliseconds."""
    start = time.perf_counter()
    with session_scope(factory) as db:
        view = sessions.start_session(db, slug, sessions.SignUp("direct", worker))
    sign_up_ms = (time.perf_counter() - start) * 1000
    answers = []
    assert view.token is not None
    for trial in view.trials:
        start = time.perf_counter()
        with session_scope(factory) as db:
            sessions.submit_answer(db, view.token, trial.id, sessions.AnswerIn(ANSWER, 1000))
        answers.append((time.perf_counter() - start) * 1000)
    with session_scope(factory) as db:
        sessions.complete_session(db, view.token)
    return sign_up_ms, answers


def run(url: str, sizes: list[int], probe: int) -> list[dict[str, Any]]:
    migrate(url)
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    slug = f"scale-{secrets.token_hex(3)}"
    _build_study(factory, slug)
    results = []
    have = 0
    try:
        for size in sorted(sizes):
            while have < size:
                _participant(factory, slug, f"fill-{have}")
                have += 1
            sign_ups: list[float] = []
            answers: list[float] = []
            for i in range(probe):
                s, a = _participant(factory, slug, f"probe-{size}-{i}")
                sign_ups.append(s)
                answers.extend(a)
            have += probe
            row = {
                "participants_before": size,
                "sign_up_ms_p50": round(statistics.median(sign_ups), 2),
                "sign_up_ms_p99": round(_percentile(sign_ups, 99), 2),
                "answer_ms_p50": round(statistics.median(answers), 2),
                "answer_ms_p99": round(_percentile(answers, 99), 2),
            }
            print(f"  {size:>6} participants before: sign-up p50 {row['sign_up_ms_p50']} ms, "
                  f"p99 {row['sign_up_ms_p99']} ms; answer p50 {row['answer_ms_p50']} ms, "
                  f"p99 {row['answer_ms_p99']} ms", flush=True)
            results.append(row)
    finally:
        engine.dispose()
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--database", choices=["sqlite", "postgres", "both"], default="both")
    parser.add_argument("--sizes", type=int, nargs="+", default=[0, 300, 1500])
    parser.add_argument("--probe", type=int, default=50)
    args = parser.parse_args()
    figures: dict[str, Any] = {
        "benchmark": "assignment_scaling",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "platform": platform.platform()},
        "probe": args.probe,
    }
    if args.database in ("sqlite", "both"):
        with tempfile.TemporaryDirectory() as folder:
            print("sqlite (file, WAL):")
            figures["sqlite"] = run(f"sqlite:///{folder}/scale.db", args.sizes, args.probe)
    if args.database in ("postgres", "both"):
        with scratch_database("demeanor_bench") as url:
            print("postgresql (local):")
            figures["postgres"] = run(sqlalchemy_url(url), args.sizes, args.probe)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
