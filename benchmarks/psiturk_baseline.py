"""The baseline of ``study_load.py``: psiTurk 3.3.1 measured on this machine, in the same run.

ANCHORS.md's psiTurk figures were measured on another day, and these shared machines drift by
20 % or more within an hour, so a ratio against fixed figures says as much about the hour as
about the code. This module measures psiTurk itself, beside Demeanor, the way ANCHORS.md
describes it:

* **Install:** psiTurk 3.3.1 from the package registry into a virtual environment of its own,
  outside the repository (``~/.cache/demeanor-benchmarks/psiturk-3.3.1``, or
  ``$DEMEANOR_BENCHMARK_CACHE``); nothing of it is part of this project. Two adjustments make
  it start on Python 3.11 today: its pinned pyOpenSSL 22.0 fails against the cryptography that
  pip now installs beside it (``AttributeError: ... GEN_EMAIL``), so pyOpenSSL is upgraded
  after it; and psycopg2 is added for its PostgreSQL runs (psiTurk talks to databases through
  SQLAlchemy 1.3, which has no psycopg 3 driver).
* **Server:** its production server, ``psiturk-server`` (gunicorn + gevent; ``threads = auto``
  gives 2 x cores + 1 = 5 workers on 2 cores), its example project from
  ``psiturk-setup-example``, a fresh database for every run (a SQLite file, or a PostgreSQL
  database created for the run and dropped after it), three conditions (the paper's three
  datasets; the count-then-insert allocation is what ANCHORS.md calls racy), access log off.
* **Participant:** the 13 requests psiTurk's own JavaScript (``psiturk.js`` and the example's
  ``task.js``) makes, in its order: ``GET /exp`` (the allocation, which inserts the participant),
  ``GET /sync/<id>`` (the task data's fetch), the six page preloads, ``PUT /sync/<id>`` and
  ``POST /inexp`` as the task starts, ``PUT /sync/<id>`` with 12 trials of 4 Likert answers and
  the questionnaire, ``GET /compute_bonus`` and ``GET /complete``. Closed loop, no think time,
  a keep-alive connection of its own for each participant (as Demeanor's crowd), the same HTTP
  client as Demeanor's crowd (``service.simulation.http_client``), so both servers are driven
  at the same client cost.
* **Counted:** participants per second, p50/p99 per request kind (``allocation`` is ``/exp``),
  failures by status, the server's CPU (its process group, from ``/proc``) per participant, and
  afterwards, in psiTurk's own table, the participants whose status is COMPLETED with all 12
  trials in their stored data (must equal those the crowd completed).

Run alone from the repository root to see psiTurk's figures on this machine:
``.venv/bin/python benchmarks/psiturk_baseline.py [--participants 1000] [--concurrency 8,32,128]
[--databases sqlite,postgres]``; ``study_load.py`` imports ``measure`` and runs it beside each
of its own runs.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import sqlite3
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from scratch_postgres import scratch_database  # noqa: E402  (the module beside this script)

from service.simulation import http_client  # noqa: E402
from service.simulation.http_client import HttpClient, TransportError  # noqa: E402
from service.simulation.local_server import (  # noqa: E402
    free_port,
    process_cpu_seconds,
    stop_process_group,
)

PSITURK_VERSION = "3.3.1"
# Installed after psiTurk (see the module docstring); pinned so that every run measures the
# same server.
PSITURK_FIXES = ("pyopenssl==26.5.1", "psycopg2-binary==2.9.13")
TRIALS = 12
ITEMS = ("submissive", "withdrawn", "dominant", "confident")
PRELOADED_PAGES = (
    "instructions/instruct-1.html", "instructions/instruct-2.html",
    "instructions/instruct-3.html", "instructions/instruct-ready.html",
    "stage.html", "postquestionnaire.html",
)
REQUEST_KINDS = ("allocation", "fetch", "preload", "save", "inexp", "bonus", "complete")
COMPLETED = 3  # psiturk_statuses.COMPLETED


def cache_root() -> Path:
    return Path(os.environ.get("DEMEANOR_BENCHMARK_CACHE",
                               Path.home() / ".cache" / "demeanor-benchmarks"))


def ensure_installed(root: Path | None = None) -> Path:
    """psiTurk's virtual environment, created on the first call; returns its ``bin`` folder."""
    venv = (root or cache_root()) / f"psiturk-{PSITURK_VERSION}"
    bin_dir = venv / "bin"
    marker = venv / ".demeanor-installed"
    if marker.exists():
        return bin_dir
    print(f"installing psiTurk {PSITURK_VERSION} into {venv} (once; about a minute)")
    sys.stdout.flush()
    pip = [str(bin_dir / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    _setup_step([sys.executable, "-m", "venv", "--clear", str(venv)])
    _setup_step([*pip, f"psiturk=={PSITURK_VERSION}"])
    # pip warns that pyOpenSSL no longer matches psiTurk's pin: that is the point.
    _setup_step([*pip, *PSITURK_FIXES])
    marker.write_text(f"psiturk=={PSITURK_VERSION} {' '.join(PSITURK_FIXES)}\n")
    return bin_dir


def _setup_step(command: list[str]) -> None:
    """Run one step of the install; a failure says which step, what it printed, and how to
    benchmark without psiTurk."""
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        output = (done.stderr or done.stdout).strip().splitlines()[-15:]
        raise SystemExit(
            f"installing psiTurk failed at: {' '.join(command)}\n" + "\n".join(output)
            + "\n(no access to the package registry? --baseline anchors compares against "
            "ANCHORS.md's fixed figures instead)"
        )


def _config(port: int, database_url: str) -> str:
    return f"""\
[HIT Configuration]
title = Demeanor benchmark baseline
[Database Parameters]
database_url = {database_url}
[Server Parameters]
host = 127.0.0.1
port = {port}
accesslog = /dev/null
logfile = server.log
loglevel = 2
threads = auto
[Task Parameters]
num_conds = 3
num_counters = 1
"""


class PsiturkServer:
    """``psiturk-server`` on 127.0.0.1 over psiTurk's example project; a context manager."""

    def __init__(self, bin_dir: Path, folder: Path, database_url: str) -> None:
        self.bin_dir = bin_dir
        self.folder = folder
        self.database_url = database_url
        self.port = free_port()
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def project(self) -> Path:
        return self.folder / "psiturk-example"

    def start(self) -> PsiturkServer:
        self.folder.mkdir(parents=True, exist_ok=True)
        subprocess.run([str(self.bin_dir / "psiturk-setup-example")], cwd=self.folder,
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        (self.project / "config.txt").write_text(_config(self.port, self.database_url))
        env = {key: value for key, value in os.environ.items()
               if not key.startswith(("PSITURK_", "VIRTUAL_ENV"))}
        with (self.folder / "stdout.log").open("wb") as log:
            self.process = subprocess.Popen(
                [str(self.bin_dir / "psiturk-server")], cwd=self.project, env=env,
                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        self._wait_ready()
        return self

    def _wait_ready(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process is not None and self.process.poll() is not None:
                raise RuntimeError(f"psiturk-server exited with {self.process.returncode}:\n"
                                   f"{self.log()}")
            try:
                with urllib.request.urlopen(f"{self.url}/favicon.ico", timeout=2) as response:
                    if response.status == 200:
                        return
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"psiturk-server did not answer within {timeout_s:.0f} s:\n"
                           f"{self.log()}")

    def log(self) -> str:
        texts = []
        for path in (self.folder / "stdout.log", self.project / "server.log"):
            if path.exists():
                texts.append(path.read_text(errors="replace")[-3000:])
        return "\n".join(texts)

    def cpu_seconds(self) -> float:
        """User + system CPU of gunicorn's master and workers so far (Linux ``/proc``)."""
        if self.process is None:
            return 0.0
        return sum(_cpu_seconds(pid) for pid in _process_tree(self.process.pid))

    def stop(self, timeout_s: float = 15.0) -> None:
        stop_process_group(self.process, timeout_s)  # gunicorn's master and its workers

    def __enter__(self) -> PsiturkServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _process_tree(pid: int) -> list[int]:
    pids, pending = [], [pid]
    while pending:
        current = pending.pop()
        pids.append(current)
        try:
            children = Path(f"/proc/{current}/task/{current}/children").read_text().split()
        except FileNotFoundError:
            continue
        pending.extend(int(child) for child in children)
    return pids


def _cpu_seconds(pid: int) -> float:
    # With the reaped children's: a gunicorn worker that was replaced still counts.
    try:
        return process_cpu_seconds(pid, reaped_children=True)
    except FileNotFoundError:
        return 0.0


def _task_data(worker: str, assignment: str, hit: str, unique_id: str,
               records: list[dict[str, Any]], questions: dict[str, str]) -> bytes:
    """The body of psiTurk's ``PUT /sync/<id>``: its Backbone ``TaskData`` model, whole."""
    return json.dumps({
        "id": unique_id, "condition": 0, "counterbalance": 0, "assignmentId": assignment,
        "workerId": worker, "hitId": hit, "currenttrial": len(records), "bonus": 0,
        "data": records, "questiondata": questions,
        "eventdata": [{"eventtype": "initialized", "value": None, "timestamp": 0},
                      {"eventtype": "window_resize", "value": [1280, 800], "timestamp": 1}],
        "useragent": "demeanor-benchmark", "mode": "debug",
    }).encode()


def _trial_records(unique_id: str, rng_seed: int) -> list[dict[str, Any]]:
    records = []
    for trial in range(TRIALS):
        answers = {item: 1 + (rng_seed + trial * 7 + index) % 5
                   for index, item in enumerate(ITEMS)}
        records.append({
            "uniqueid": unique_id, "current_trial": trial, "dateTime": 1_765_500_000_000 + trial,
            "trialdata": {"phase": "TEST", "stimulus": f"gait-{trial}", "hit": True,
                          "rt": 4321 + trial, **answers},
        })
    return records


class _Run:
    def __init__(self, url: str, participants: int, concurrency: int,
                 max_seconds: float) -> None:
        self.url = url
        self.participants = participants
        self.concurrency = concurrency
        self.max_seconds = max_seconds
        self.run_id = secrets.token_hex(4)
        self.latencies: dict[str, list[float]] = {kind: [] for kind in REQUEST_KINDS}
        self.failures: Counter[str] = Counter()
        self.completed = 0
        self.next_index = 0
        self.deadline = 0.0

    async def request(self, client: HttpClient, kind: str, method: str, path: str,
                      body: bytes | None = None, content_type: str | None = None) -> bytes:
        headers = {"Content-Type": content_type} if content_type else {}
        started = time.perf_counter()
        try:
            response = await client.request(method, self.url + path, headers=headers,
                                            content=body)
        except TransportError:
            self.failures[f"{kind}:transport"] += 1
            raise
        self.latencies[kind].append(time.perf_counter() - started)
        if response.status_code != 200:
            self.failures[f"{kind}:{response.status_code}"] += 1
            raise _Failed
        return response.content

    async def participant(self, client: HttpClient, index: int) -> None:
        worker, assignment = f"w{self.run_id}{index}", f"a{self.run_id}{index}"
        hit = f"debug{self.run_id}"
        unique_id = f"{worker}:{assignment}"
        await self.request(client, "allocation", "GET",
                           f"/exp?hitId={hit}&assignmentId={assignment}&workerId={worker}"
                           "&mode=debug")
        await self.request(client, "fetch", "GET", f"/sync/{unique_id}")
        for page in PRELOADED_PAGES:
            await self.request(client, "preload", "GET", f"/{page}")
        await self.request(client, "save", "PUT", f"/sync/{unique_id}",
                           _task_data(worker, assignment, hit, unique_id, [], {}),
                           "application/json")
        await self.request(client, "inexp", "POST", "/inexp", f"uniqueId={unique_id}".encode(),
                           "application/x-www-form-urlencoded")
        records = _trial_records(unique_id, index)
        records.append({"uniqueid": unique_id, "current_trial": TRIALS,
                        "dateTime": 1_765_500_000_100,
                        "trialdata": {"phase": "postquestionnaire", "status": "submit"}})
        questions = {"engagement": "5", "difficulty": "2"}
        await self.request(client, "save", "PUT", f"/sync/{unique_id}",
                           _task_data(worker, assignment, hit, unique_id, records, questions),
                           "application/json")
        await self.request(client, "bonus", "GET", f"/compute_bonus?uniqueId={unique_id}")
        await self.request(client, "complete", "GET",
                           f"/complete?uniqueId={unique_id}&mode=debug")
        self.completed += 1

    async def worker(self) -> None:
        while self.next_index < self.participants and time.perf_counter() < self.deadline:
            index = self.next_index
            self.next_index += 1
            # A connection per participant, as Demeanor's crowd opens (a browser of its own):
            # gunicorn's workers share one listening socket, and a connection is served for
            # its whole life by the worker that accepted it. Kept for every participant of a
            # slot, all 8 of a run's connections once landed in one of the 5 workers.
            async with HttpClient(timeout_s=60.0) as client:
                try:
                    await self.participant(client, index)
                except (_Failed, TransportError):
                    continue

    async def run(self) -> float:
        started = time.perf_counter()
        self.deadline = started + self.max_seconds
        await asyncio.gather(*(self.worker() for _ in range(self.concurrency)))
        return time.perf_counter() - started


class _Failed(Exception):
    """A request answered with a status other than 200 (counted in ``failures``)."""


def _percentile_ms(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return round(1000 * ordered[min(len(ordered) - 1, int(q * len(ordered)))], 2)


@contextmanager
def _database(backend: str, folder: Path) -> Iterator[str]:
    if backend == "sqlite":
        yield f"sqlite:///{folder / 'participants.db'}"
        return
    with scratch_database("demeanor_psiturk") as url:
        # psiTurk declares its data column TEXT unless its URL says ``postgres://`` (TEXT(n),
        # which PostgreSQL refuses, otherwise); libpq reads that scheme too.
        yield url.replace("postgresql://", "postgres://", 1)


def _assignments(database_url: str) -> list[tuple[Any, ...]]:
    """(status, condition, data) of every row of psiTurk's participant table."""
    query = "SELECT status, cond, datastring FROM assignments"
    if database_url.startswith("sqlite:///"):
        with sqlite3.connect(database_url.removeprefix("sqlite:///")) as conn:
            return conn.execute(query).fetchall()
    import psycopg

    with psycopg.connect(database_url, connect_timeout=5) as conn:
        return conn.execute(query).fetchall()


def _stored_participants(rows: list[tuple[Any, ...]]) -> int:
    """psiTurk's participants that are COMPLETED with every trial in their stored data."""
    stored = 0
    for status, _, datastring in rows:
        if status != COMPLETED or not datastring:
            continue
        trials = [r for r in json.loads(datastring)["data"]
                  if r["trialdata"].get("phase") == "TEST"
                  and all(item in r["trialdata"] for item in ITEMS)]
        stored += len(trials) == TRIALS
    return stored


def measure(backend: str, participants: int, concurrency: int, *,
            max_seconds: float = 300.0, bin_dir: Path | None = None) -> dict[str, Any]:
    """One run of psiTurk on a fresh database: its figures as a dict (see the docstring)."""
    bin_dir = bin_dir or ensure_installed()
    with tempfile.TemporaryDirectory(prefix=f"psiturk-{backend}-") as tmp, \
            _database(backend, Path(tmp)) as database_url, \
            PsiturkServer(bin_dir, Path(tmp), database_url) as server:
        run = _Run(server.url, participants, concurrency, max_seconds)
        cpu_before = server.cpu_seconds()
        client_before = time.process_time()
        seconds = http_client.run(run.run())
        client_cpu = time.process_time() - client_before
        server_cpu = server.cpu_seconds() - cpu_before
        server.stop()
        rows = _assignments(database_url)
    stored = _stored_participants(rows)
    conditions = Counter(cond for _, cond, _ in rows)
    return {
        "server": f"psiTurk {PSITURK_VERSION}",
        "database": backend,
        "participants": participants,
        "concurrency": concurrency,
        "seconds": round(seconds, 2),
        "participants_per_s": round(run.completed / seconds, 1),
        "participants_completed": run.completed,
        "participants_stored": stored,
        "stored_equals_completed": stored == run.completed,
        # Its allocation counts, then inserts, unlocked (ANCHORS.md): how far apart the
        # conditions' participant counts ended (a balanced allocator keeps it at most 1).
        "condition_counts": [conditions[c] for c in sorted(conditions)],
        "condition_spread": max(conditions.values()) - min(conditions.values()),
        "failures": dict(run.failures),
        "latency_ms": {kind: {"n": len(values), "p50": _percentile_ms(values, 0.50),
                              "p99": _percentile_ms(values, 0.99)}
                       for kind, values in run.latencies.items()},
        "server_cpu_ms_per_participant": round(1000 * server_cpu / max(run.completed, 1), 1),
        "client_cpu_ms_per_participant": round(1000 * client_cpu / max(run.completed, 1), 1),
    }


def describe(row: dict[str, Any]) -> str:
    allocation = row["latency_ms"]["allocation"]
    return (f"{row['server']} {row['database']:<8} N={row['participants']:<5} "
            f"C={row['concurrency']:<4} {row['participants_per_s']:>7.1f} participants/s, "
            f"allocation p50 {allocation['p50']} p99 {allocation['p99']} ms, server CPU "
            f"{row['server_cpu_ms_per_participant']} ms/participant (crowd client "
            f"{row['client_cpu_ms_per_participant']}), completed/stored "
            f"{row['participants_completed']}/{row['participants_stored']}, failures "
            f"{row['failures'] or 'none'}, conditions {row['condition_counts']} (spread "
            f"{row['condition_spread']})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=int, default=1000)
    parser.add_argument("--concurrency", default="8,32,128")
    parser.add_argument("--databases", default="sqlite,postgres")
    parser.add_argument("--max-seconds", type=float, default=300.0)
    args = parser.parse_args(argv)
    bin_dir = ensure_installed()
    rows = []
    for backend in [b.strip() for b in args.databases.split(",") if b.strip()]:
        for concurrency in [int(c) for c in args.concurrency.split(",") if c.strip()]:
            row = measure(backend, args.participants, concurrency,
                          max_seconds=args.max_seconds, bin_dir=bin_dir)
            rows.append(row)
            print(describe(row))
            sys.stdout.flush()
    print(json.dumps({"benchmark": "psiturk_baseline", "runs": rows}))
    return 0 if all(r["stored_equals_completed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
