"""Benchmark: the study service under a simulated crowd, on SQLite and on PostgreSQL.

For each database, real ``demeanor serve`` processes on 127.0.0.1 (SQLite: one process on a
temporary file; PostgreSQL: two processes on one database created for the run, the crowd spread
over both ports), the demo study (179 gaits: CMU 6, ICT 6, BML 12 per participant, one attention
check), then ``demeanor simulate``'s crowd (``service.simulation``) with N participants at
concurrency C: a closed loop, no think time. One participant is what the study page sends: one
sign-up, one download of the session's clips (one bundle, gzip), one answer per trial (7 or 13
trials) and one completion: 10 or 16 requests (psiTurk's participant in ANCHORS.md is 13).

Reported per run: participants (completed sessions) and answers per second, p50/p99 latency per
request type (session = allocation, stimulus = the bundle, answer, complete), answers sent,
acknowledged and stored (counted in the database afterwards; stored must equal acknowledged),
failures by status, and the answer rows already in the database before the run (runs share one
database per backend, so later runs show whether speed stays flat as the tables grow).

The baseline is psiTurk 3.3.1, **measured in the same run** (``benchmarks/psiturk_baseline.py``:
its production server and example project on a fresh database of the same kind, driven by the
same HTTP client with the 13 requests its JavaScript makes, at the same N and C), right before
or after each Demeanor run (the order alternates by repeat), so that both see the same hour of
this drifting machine. The ratio ``vs_psiturk`` is against that run; ``vs_anchors`` is against
ANCHORS.md's fixed figures, kept for reference. ``--baseline anchors`` skips psiTurk and uses
only the fixed figures (no install, half the time).

Before the measured runs, an unmeasured crowd of ``--warm-up`` participants (200) per backend
takes the servers' and the crowd's start-up work (cache builds, kernels loading, features).

``--repeats K`` runs every (N, C) K times, in K rounds over all of them so that a drift of the
machine touches each alike, and ends with the medians per (database, N, C): ANCHORS.md's psiTurk
figures are medians of 4 runs, and on these shared machines one run can be 20 % off its
neighbours.

Bounded: each run stops starting participants after ``--max-seconds``; servers are stopped by
their PIDs and the PostgreSQL database is dropped at the end, also after an error.

Run from the repository root:
``.venv/bin/python benchmarks/study_load.py [--participants 100,1000] [--concurrency 32,128]
[--databases sqlite,postgres] [--repeats 4] [--baseline measured|anchors]``. The last line
printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import psiturk_baseline  # noqa: E402  (the modules beside this script)
from scratch_postgres import scratch_database, sqlalchemy_url  # noqa: E402
from sqlalchemy import func, select  # noqa: E402

from service.db.engine import make_engine, make_sessionmaker, session_scope  # noqa: E402
from service.db.models.study import Answer, Participant, StimulusAllocation  # noqa: E402
from service.simulation import http_client  # noqa: E402
from service.simulation.crowd import REQUEST_KINDS, CrowdConfig, run_crowd  # noqa: E402
from service.simulation.local_server import LocalServer  # noqa: E402

# ANCHORS.md: psiTurk 3.3.1, 1,000 participants, participants/s and allocation p99 (ms).
PSITURK = {
    "sqlite": {8: (32, 197), 32: (31, 516), 128: (34, 1700)},
    "postgres": {8: (38, 204), 32: (37, 422), 128: (37, 1400)},
}


def _ints(text: str) -> list[int]:
    return [int(part) for part in text.split(",") if part.strip()]


def count_answers(url: str, run_id: str | None = None) -> tuple[int, int]:
    """(answers, distinct trials answered) in the database, of one run's workers if given."""
    engine = make_engine(url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            query = select(func.count(Answer.id), func.count(func.distinct(Answer.trial_id)))
            if run_id is not None:
                query = query.join(Participant, Participant.id == Answer.participant_id).where(
                    Participant.worker_id.like(f"sim-{run_id}-%")
                )
            answers, trials = session.execute(query).one()
            return int(answers), int(trials)
    finally:
        engine.dispose()


def allocation_spread(url: str) -> int:
    """The largest difference between two gaits' allocation counts within one dataset (the
    study service keeps it at most 1: balanced assignment, issue 3)."""
    engine = make_engine(url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            spreads = session.execute(
                select(func.max(StimulusAllocation.n_allocated)
                       - func.min(StimulusAllocation.n_allocated))
                .group_by(StimulusAllocation.dataset_id)
            ).scalars().all()
            return int(max(spreads, default=0))
    finally:
        engine.dispose()


def warm_up(servers: list[LocalServer], participants: int, seed: int,
            known_clips: dict[str, Any]) -> None:
    """A crowd that is not measured: the servers' start-up work (the stimulus cache's build,
    the classifier's kernels loading in the background, the first queries' plans) and the
    crowd's own (decoding each clip and its features) happen here, not in the first measured
    run. What it learned of the clips goes into ``known_clips``, for the measured crowds."""
    config = CrowdConfig(urls=tuple(s.url for s in servers), study="demo",
                         participants=participants, concurrency=8, seed=seed + 10_000)
    started = time.perf_counter()
    report = http_client.run(run_crowd(config))
    known_clips.update(report.clips)
    print(f"warm-up: {report.sessions_completed} participants in "
          f"{time.perf_counter() - started:.1f} s (not counted); the crowd knows "
          f"{len(known_clips)} clips")


def run_pair(backend: str, url: str, servers: list[LocalServer], participants: int,
             concurrency: int, seed: int, max_seconds: float, *, baseline: str,
             psiturk_first: bool, known_clips: dict[str, Any]) -> dict[str, Any]:
    """Demeanor's run and, with ``baseline="measured"``, psiTurk's beside it (in the order
    given), as one row whose ``vs_psiturk`` is the ratio of the two."""
    measured = None
    if baseline == "measured" and psiturk_first:
        measured = psiturk_baseline.measure(backend, participants, concurrency,
                                            max_seconds=max_seconds)
    row = run_one(backend, url, servers, participants, concurrency, seed, max_seconds,
                  known_clips)
    if baseline == "measured" and not psiturk_first:
        measured = psiturk_baseline.measure(backend, participants, concurrency,
                                            max_seconds=max_seconds)
    anchor_rate, anchor_p99 = PSITURK[backend].get(concurrency, (None, None))
    rate = row["participants_per_s"]
    row["vs_anchors"] = None if anchor_rate is None else round(rate / anchor_rate, 2)
    row["anchors_participants_per_s"] = anchor_rate
    row["anchors_allocation_p99_ms"] = anchor_p99
    if measured is not None:
        row["psiturk"] = measured
        row["psiturk_first"] = psiturk_first
        row["psiturk_participants_per_s"] = measured["participants_per_s"]
        row["psiturk_allocation_p99_ms"] = measured["latency_ms"]["allocation"]["p99"]
        row["vs_psiturk"] = round(rate / measured["participants_per_s"], 2)
    else:
        row["psiturk_participants_per_s"] = anchor_rate
        row["psiturk_allocation_p99_ms"] = anchor_p99
        row["vs_psiturk"] = row["vs_anchors"]
    row["baseline"] = "measured in this run" if measured is not None else "ANCHORS.md"
    return row


def run_one(backend: str, url: str, servers: list[LocalServer], participants: int,
            concurrency: int, seed: int, max_seconds: float,
            known_clips: dict[str, Any]) -> dict[str, Any]:
    before, _ = count_answers(url)
    config = CrowdConfig(urls=tuple(s.url for s in servers), study="demo",
                         participants=participants, concurrency=concurrency, seed=seed,
                         max_seconds=max_seconds, known_clips=dict(known_clips))
    cpu_before = sum(s.cpu_seconds() for s in servers)
    load_before = os.getloadavg()[0]
    client_before = time.process_time()
    report = http_client.run(run_crowd(config))
    client_cpu = time.process_time() - client_before
    known_clips.update(report.clips)
    server_cpu = sum(s.cpu_seconds() for s in servers) - cpu_before
    stored, distinct = count_answers(url, config.run_id)
    summary = report.summary()
    return {
        "database": backend,
        "processes": len(servers),
        "load_average_1min_before": round(load_before, 2),
        "participants": participants,
        "concurrency": concurrency,
        "answers_in_db_before": before,
        "seconds": summary["seconds"],
        "stopped_early": summary["stopped_early"],
        "participants_per_s": summary["sessions_per_s"],
        "answers_per_s": summary["answers_per_s"],
        "sessions_completed": summary["sessions_completed"],
        "answers_sent": report.answers_sent,
        "answers_acknowledged": report.answers_acknowledged,
        "answers_stored": stored,
        "stored_equals_acknowledged": stored == report.answers_acknowledged == distinct,
        "allocation_spread_within_datasets": allocation_spread(url),
        "failures": summary["failures"],
        "latency_ms": summary["latency_ms"],
        # CPU the server processes spent, per completed participant: unlike wall-clock rates
        # this barely depends on what else the machine is running.
        "server_cpu_ms_per_participant": round(
            1000 * server_cpu / max(summary["sessions_completed"], 1), 1
        ),
        # The crowd shares the machine's cores with the servers: its CPU is load they lose.
        "client_cpu_ms_per_participant": round(
            1000 * client_cpu / max(summary["sessions_completed"], 1), 1
        ),
        "server_libraries": sorted(set().union(*(s.loaded_libraries() for s in servers))),
    }


def print_run(row: dict[str, Any]) -> None:
    lat = row["latency_ms"]
    print(
        f"{row['database']:<8} x{row['processes']}  N={row['participants']:<5} "
        f"C={row['concurrency']:<4} {row['participants_per_s']:>7.1f} participants/s "
        f"{row['answers_per_s']:>8.1f} answers/s  {row['seconds']:>7.1f} s  "
        f"sent/ack/stored {row['answers_sent']}/{row['answers_acknowledged']}/"
        f"{row['answers_stored']}  failures {row['failures'] or 'none'}  allocation spread "
        f"{row['allocation_spread_within_datasets']}"
    )
    print(f"          server CPU {row['server_cpu_ms_per_participant']} ms/participant "
          f"(ANCHORS.md: psiTurk about 50), crowd client CPU "
          f"{row['client_cpu_ms_per_participant']} ms/participant; server uses "
          f"{'+'.join(row['server_libraries']) or 'asyncio+h11'}; "
          f"load average before {row['load_average_1min_before']}")
    print("          " + "  ".join(
        f"{kind} p50 {lat[kind]['p50']} p99 {lat[kind]['p99']} ms" for kind in REQUEST_KINDS
        if lat[kind]["n"]
    ))
    if "psiturk" in row:
        print(f"          {psiturk_baseline.describe(row['psiturk'])}"
              f"{' (run first)' if row['psiturk_first'] else ''}")
    if row["psiturk_participants_per_s"]:
        anchors = ("" if row["anchors_participants_per_s"] is None else
                   f"; ANCHORS.md's {row['anchors_participants_per_s']}/s -> "
                   f"{row['vs_anchors']}x")
        print(f"          -> {row['vs_psiturk']}x psiTurk's participants/s "
              f"({row['baseline']}){anchors}")
    sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=_ints, default=[100, 1000])
    parser.add_argument("--concurrency", type=_ints, default=[32, 128])
    parser.add_argument("--databases", default="sqlite,postgres")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warm-up", type=int, default=200, metavar="N",
                        help="participants of an unmeasured crowd per backend first (0: none)")
    parser.add_argument("--max-seconds", type=float, default=300.0,
                        help="per run: stop starting participants after this long")
    parser.add_argument("--repeats", type=int, default=1, metavar="K",
                        help="run every (N, C) K times and report the medians (psiTurk's "
                             "figures are medians of 4)")
    parser.add_argument("--baseline", choices=("measured", "anchors"), default="measured",
                        help="psiTurk measured beside each run (default), or only ANCHORS.md's "
                             "fixed figures")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats is {args.repeats}; expected 1 or more")
    backends = [b.strip() for b in args.databases.split(",") if b.strip()]
    unknown = sorted(set(backends) - {"sqlite", "postgres"})
    if unknown:
        parser.error(f"--databases has {unknown}; allowed: sqlite, postgres")

    results: list[dict[str, Any]] = []
    started = time.perf_counter()
    print(f"study load: {platform.node()} ({os.cpu_count()} cores), python "
          f"{platform.python_version()}; demo study, closed loop, no think time; baseline "
          f"{'psiTurk measured in this run' if args.baseline == 'measured' else 'ANCHORS.md'}")
    if args.baseline == "measured":
        psiturk_baseline.ensure_installed()
    for backend in backends:
        with tempfile.TemporaryDirectory(prefix=f"demeanor-load-{backend}-") as tmp, \
                ExitStack() as stack:
            folder = Path(tmp)
            env = {"DEMEANOR_EMBEDDED_WORKER": "false"}
            # No access log: one line per request is CPU the server would not spend measuring.
            quiet = {"extra_env": env, "access_log": False}
            if backend == "sqlite":
                url = f"sqlite:///{folder / 'load.db'}"
                servers = [stack.enter_context(LocalServer(url, folder / "a", **quiet))]
            else:
                url = sqlalchemy_url(
                    stack.enter_context(scratch_database("demeanor_bench")))
                # The first migrates and seeds the demo study; the second finds it there.
                servers = [stack.enter_context(LocalServer(url, folder / "a", **quiet))]
                servers.append(stack.enter_context(LocalServer(url, folder / "b", **quiet)))
            # The crowd's knowledge of these servers' clips, from one run to the next.
            known_clips: dict[str, Any] = {}
            if args.warm_up:
                warm_up(servers, args.warm_up, args.seed, known_clips)
            for repeat in range(args.repeats):
                for participants in args.participants:
                    for concurrency in args.concurrency:
                        row = run_pair(backend, url, servers, participants, concurrency,
                                       args.seed, args.max_seconds, baseline=args.baseline,
                                       psiturk_first=repeat % 2 == 1,
                                       known_clips=known_clips)
                        row["repeat"] = repeat
                        results.append(row)
                        print_run(row)
    medians = median_rows(results) if args.repeats > 1 else []
    for row in medians:
        print_median(row)
    all_stored = all(r["stored_equals_acknowledged"] for r in results)
    psiturk_stored = all(r["psiturk"]["stored_equals_completed"] for r in results
                         if "psiturk" in r)
    print(f"stored == acknowledged in every run: {all_stored}; psiTurk stored every "
          f"completed participant: {psiturk_stored}; "
          f"total {time.perf_counter() - started:.0f} s")
    print(json.dumps({"benchmark": "study_load", "machine_cores": os.cpu_count(),
                      "stored_equals_acknowledged": all_stored, "repeats": args.repeats,
                      "medians": medians, "runs": results}))
    return 0 if all_stored else 1


def median_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (database, N, C): the median and range of participants/s over the repeats, the
    median ratio to psiTurk and the median answer p99."""
    groups: dict[tuple[str, int, int], list[dict[str, Any]]] = {}
    for row in results:
        key = (row["database"], row["participants"], row["concurrency"])
        groups.setdefault(key, []).append(row)
    medians = []
    for (database, participants, concurrency), rows in groups.items():
        rates = [r["participants_per_s"] for r in rows]
        rate = statistics.median(rates)
        baselines = [r["psiturk_participants_per_s"] for r in rows
                     if r["psiturk_participants_per_s"] is not None]
        psiturk = statistics.median(baselines) if baselines else None
        ratios = [r["vs_psiturk"] for r in rows if r["vs_psiturk"] is not None]
        anchors = rows[0]["anchors_participants_per_s"]
        medians.append({
            "database": database,
            "participants": participants,
            "concurrency": concurrency,
            "runs": len(rows),
            "baseline": rows[0]["baseline"],
            "participants_per_s": round(rate, 1),
            "participants_per_s_range": [min(rates), max(rates)],
            "psiturk_participants_per_s": None if psiturk is None else round(psiturk, 1),
            # The ratio of the medians, and the range of the runs' own ratios.
            "vs_psiturk": None if psiturk is None else round(rate / psiturk, 2),
            "vs_psiturk_range": [min(ratios), max(ratios)] if ratios else None,
            "vs_anchors": None if anchors is None else round(rate / anchors, 2),
            "answer_p99_ms": round(
                statistics.median(r["latency_ms"]["answer"]["p99"] for r in rows), 1
            ),
            # Rounded: the median of an even count is a mean, printed as 5.949999999999999.
            "server_cpu_ms_per_participant": round(statistics.median(
                r["server_cpu_ms_per_participant"] for r in rows
            ), 2),
        })
    return medians


def print_median(row: dict[str, Any]) -> None:
    low, high = row["participants_per_s_range"]
    anchors = "" if row["vs_anchors"] is None else f"; {row['vs_anchors']}x ANCHORS.md"
    versus = "" if row["vs_psiturk"] is None else (
        f" = {row['vs_psiturk']}x psiTurk's {row['psiturk_participants_per_s']}/s "
        f"({row['baseline']}; runs' ratios {row['vs_psiturk_range'][0]}-"
        f"{row['vs_psiturk_range'][1]}x{anchors})")
    print(f"median of {row['runs']}: {row['database']:<8} N={row['participants']:<5} "
          f"C={row['concurrency']:<4} {row['participants_per_s']:>7.1f} participants/s"
          f"{versus} (runs {low:.1f}-{high:.1f}), answer p99 {row['answer_p99_ms']} ms, "
          f"server CPU {row['server_cpu_ms_per_participant']} ms/participant")


if __name__ == "__main__":
    sys.exit(main())
