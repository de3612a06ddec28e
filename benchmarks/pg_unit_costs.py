"""PostgreSQL's own CPU per participant: the lane's units of work without HTTP, in one run.

Why the study-load target (5x psiTurk's participants/s) is out of reach on PostgreSQL on a
2-core machine that also runs the crowd: this measures what the database server's backend
process spends on one participant's units of work (sign-up, ten answers, completion), called in
process through the participant lane's own code (``LaneDatabase``, on its asyncpg connection),
with no HTTP, no crowd and no app framework. The backend's CPU is read from ``/proc/<pid>/stat``
(Linux; the server must be local). The baseline, measured on the same connection in the same
run, is the cheapest unit of work there is: ``SELECT 1`` in a transaction (three round trips:
BEGIN, the SELECT, COMMIT).

A fresh database on the local server (``DEMEANOR_TEST_POSTGRES_URL``, default
``postgresql://postgres@127.0.0.1:5432/test`` as admin) is created, migrated, seeded with the
demo study and dropped at the end.

Run from the repository root: ``.venv/bin/python benchmarks/pg_unit_costs.py [--participants
N]``. The last line printed is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from scratch_postgres import scratch_database, sqlalchemy_url  # noqa: E402  (beside this)

from service.db.base import utcnow  # noqa: E402
from service.db.engine import make_engine, make_sessionmaker, session_scope  # noqa: E402
from service.db.migrate import migrate  # noqa: E402
from service.demo import DEMO_SLUG, seed_demo  # noqa: E402
from service.simulation.local_server import process_cpu_seconds  # noqa: E402
from service.studies import lane as lane_cases  # noqa: E402
from service.studies import sessions  # noqa: E402
from service.web.participant_lane import LaneDatabase  # noqa: E402

# psiTurk's PostgreSQL figure at concurrency 32 (ANCHORS.md) and the target's factor.
PSITURK_PER_S = 37
TARGET_FACTOR = 5


def measure(participants: int, url: str, group: int = 4) -> dict[str, Any]:
    engine = make_engine(url)
    with session_scope(make_sessionmaker(engine)) as session:
        seed_demo(session)
    try:
        return asyncio.run(_measure(participants, LaneDatabase(engine), group))
    finally:
        engine.dispose()


async def _measure(participants: int, database: LaneDatabase, group: int) -> dict[str, Any]:
    # One unit of work at a time: the lane keeps reusing its one connection, whose backend's
    # CPU is read around each unit.
    try:
        pid = await database.run(lambda c: c.backend_pid, write=False)
        cpu: dict[str, float] = {"sign_up": 0.0, "answer": 0.0, "complete": 0.0, "select_1": 0.0}
        count: dict[str, int] = dict.fromkeys(cpu, 0)
        # This process' own CPU per unit (the lane's Python and asyncpg), beside the backend's.
        app_cpu: dict[str, float] = dict.fromkeys(cpu, 0.0)

        async def unit(kind: str, work: Callable[[Any], Any]) -> Any:
            before = process_cpu_seconds(pid)
            app_before = time.thread_time()
            # As the lane runs them: an answer and a completion without a transaction of their
            # own (LaneDatabase.run's one_write), a sign-up and the baseline in one.
            result = await database.run(work, write=True, one_write=kind in ("answer", "complete"))
            app_cpu[kind] += time.thread_time() - app_before
            cpu[kind] += process_cpu_seconds(pid) - before
            count[kind] += 1
            if result is None:
                raise RuntimeError(f"the lane handed a {kind} on; expected its common case")
            return result

        started = time.perf_counter()
        for index in range(participants):
            sign_up = sessions.SignUp(platform="direct", user_agent="pg_unit_costs")
            view = await unit(
                "sign_up", lambda c, s=sign_up: lane_cases.try_sign_up(c, DEMO_SLUG, s, utcnow())
            )
            token = view.token or ""
            for trial in view.trials:
                request = _answer_request(token, trial)
                await unit(
                    "answer", lambda c, r=request: lane_cases.try_store_new_answers(c, [r])[0]
                )
            await unit("complete", lambda c, k=token: lane_cases.try_complete(c, k, utcnow()))
            # The baseline, interleaved so that it sees the same machine.
            for _ in range(10):
                await unit("select_1", lambda c: c.execute("SELECT 1").fetchone())
            if index == 0:
                started = time.perf_counter()  # the first participant warms the statements
                cpu = dict.fromkeys(cpu, 0.0)
                app_cpu = dict.fromkeys(cpu, 0.0)
                count = dict.fromkeys(count, 0)
        seconds = time.perf_counter() - started
        # Answers in groups (LaneDatabase.store_answer under concurrency): ``group`` sessions
        # signed up, then their answers to each trial position in one unit of work.
        grouped_cpu = grouped_app_cpu = 0.0
        grouped_answers = 0
        for _ in range(participants // group if group > 1 else 0):
            views = []
            for _ in range(group):
                sign_up = sessions.SignUp(platform="direct", user_agent="pg_unit_costs")
                views.append(await database.run(
                    lambda c, s=sign_up: lane_cases.try_sign_up(c, DEMO_SLUG, s, utcnow()),
                    write=True,
                ))
            for position in range(max(len(view.trials) for view in views)):
                requests = [_answer_request(view.token or "", view.trials[position])
                            for view in views if position < len(view.trials)]
                before = process_cpu_seconds(pid)
                app_before = time.thread_time()
                outcomes = await database.run(
                    lambda c, r=requests: lane_cases.try_store_new_answers(c, r),
                    write=True, one_write=True,
                )
                grouped_app_cpu += time.thread_time() - app_before
                grouped_cpu += process_cpu_seconds(pid) - before
                grouped_answers += len(requests)
                if outcomes is None or None in outcomes:
                    raise RuntimeError("the lane handed a grouped answer on")
    finally:
        await database.aclose()
    measured = participants - 1
    per_unit = {k: 1000.0 * cpu[k] / count[k] for k in cpu if count[k]}
    per_participant = sum(cpu[k] for k in ("sign_up", "answer", "complete")) / measured
    ceiling = 2.0 / per_participant  # both cores doing nothing but this backend's work
    return {
        "participants": measured,
        "answers_per_participant": count["answer"] / measured,
        "backend_cpu_ms_per_unit": per_unit,
        "app_cpu_ms_per_unit": {k: 1000.0 * app_cpu[k] / count[k] for k in app_cpu if count[k]},
        "answers_per_group": group,
        "grouped_answer_backend_cpu_ms": 1000.0 * grouped_cpu / max(grouped_answers, 1),
        "grouped_answer_app_cpu_ms": 1000.0 * grouped_app_cpu / max(grouped_answers, 1),
        "backend_cpu_ms_per_participant": 1000.0 * per_participant,
        "select_1_baseline_ms": per_unit["select_1"],
        "participant_in_select_1_units": 1000.0 * per_participant / per_unit["select_1"],
        "ceiling_participants_per_s_on_2_cores": ceiling,
        "target_participants_per_s": PSITURK_PER_S * TARGET_FACTOR,
        "seconds": seconds,
    }


def _answer_request(token: str, trial: Any) -> lane_cases.AnswerRequest:
    """An answer of 3 to every item of ``trial``, as received now."""
    answer = sessions.AnswerIn(ratings={item["name"]: 3 for item in trial.items}, watched_ms=5000)
    return lane_cases.AnswerRequest(token, trial.id, answer, utcnow())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--participants", type=int, default=401, help="the first is a warm-up")
    parser.add_argument("--group", type=int, default=4,
                        help="answers per group in the grouped-answers phase (1: skip it)")
    args = parser.parse_args()
    if args.participants < 2:
        parser.error("--participants must be at least 2 (the first one warms up)")
    with scratch_database("demeanor_pg_unit_costs") as libpq_url:
        url = sqlalchemy_url(libpq_url)
        migrate(url)
        figures = measure(args.participants, url, args.group)
    units = figures["backend_cpu_ms_per_unit"]
    print(f"PostgreSQL backend CPU, {figures['participants']} participants in process (no HTTP):")
    app = figures["app_cpu_ms_per_unit"]
    for kind in ("sign_up", "answer", "complete", "select_1"):
        print(f"  {kind:9s} {units[kind]:.3f} ms   (this process: {app[kind]:.3f} ms)")
    if figures["answers_per_group"] > 1:
        print(f"  answer in groups of {figures['answers_per_group']}: "
              f"{figures['grouped_answer_backend_cpu_ms']:.3f} ms per answer   (this process: "
              f"{figures['grouped_answer_app_cpu_ms']:.3f} ms)")
    print(
        f"  per participant {figures['backend_cpu_ms_per_participant']:.2f} ms "
        f"({figures['answers_per_participant']:.1f} answers) = "
        f"{figures['participant_in_select_1_units']:.0f} x SELECT 1"
    )
    print(
        f"  the database alone on both cores: at most "
        f"{figures['ceiling_participants_per_s_on_2_cores']:.0f} participants/s "
        f"(target {figures['target_participants_per_s']}/s, with the apps and the crowd on the "
        "same cores)"
    )
    print(json.dumps({"benchmark": "pg_unit_costs", **figures}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
