"""Benchmark: the perception analysis at 10 k, 100 k and 1 M ratings.

For each size, a responses file in the export's long form (all 13 columns) is generated with a
latent dominance per gait (179 gaits, as in the paper), then a fresh Python process per size and
source measures

* ``csv``:  ``read_responses_csv(path)`` (parse) and ``analyze(table, splits=100)`` (analyse);
* ``rows``: ``ratings_from_rows(rows)`` over in-memory dicts (parse) and the same analysis,

with wall time (``time.perf_counter``), CPU time (``time.process_time``) and peak memory
(``VmHWM``, the peak resident size of that process; for ``rows`` the resident size of the rows
themselves is reported apart and subtracted).
Goal (issue 4): linear growth, 1 M ratings in under 10 s and under 1 GiB.

Run from the repository root: ``.venv/bin/python benchmarks/analysis_scale.py [--sizes ...]``.
The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
ITEMS = ("submissive", "withdrawn", "dominant", "confident")
COLUMNS = (
    "participant_id", "gait_id", "dataset", "item", "rating", "trial_id", "trial_position",
    "is_attention_check", "attention_passed", "watched_ms", "answered_at", "platform", "worker_id",
)  # fmt: skip
DATASETS = (("CMU", 36, 6), ("ICT", 24, 6), ("BML", 119, 12))
GOAL_SECONDS = 10.0
GOAL_BYTES = 1 << 30


def generate_rows(n_ratings: int, seed: int = 0) -> Iterator[list[str]]:
    """Rows of the responses export with a latent dominance per gait, n_ratings of them."""
    rng = np.random.default_rng(seed)
    gaits = [(name, f"{name}_{i:03d}") for name, size, _ in DATASETS for i in range(size)]
    latent = rng.normal(size=len(gaits))
    loadings = np.array([-0.7, -0.9, 0.7, 0.85])
    start = datetime(2026, 12, 1, tzinfo=UTC)
    written = 0
    participant = 0
    trial = 0
    offsets = np.cumsum([0] + [size for _, size, _ in DATASETS])
    while written < n_ratings:
        k = int(rng.integers(len(DATASETS)))
        _, size, per_person = DATASETS[k]
        shown = offsets[k] + rng.choice(size, size=per_person, replace=False)
        noise = rng.normal(scale=0.9, size=(per_person, 4))
        answers = np.clip(np.rint(3 + loadings * latent[shown, None] + noise), 1, 5).astype(int)
        pid = f"p{participant:07d}"
        for position, (g, values) in enumerate(zip(shown.tolist(), answers, strict=True)):
            trial += 1
            when = (start + timedelta(seconds=trial * 7)).isoformat()
            dataset, gait_id = gaits[g]
            watched = str(int(rng.integers(2500, 9000)))
            for item, value in zip(ITEMS, values.tolist(), strict=True):
                if written == n_ratings:
                    return
                written += 1
                yield [
                    pid, gait_id, dataset, item, str(value), str(trial), str(position),
                    "false", "", watched, when, "mturk", f"W{participant:07d}",
                ]  # fmt: skip
        participant += 1


def write_csv(path: Path, rows: Iterable[list[str]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(COLUMNS)
        writer.writerows(rows)


def memory_status_bytes(field: str) -> int:
    """``VmRSS`` (now) or ``VmHWM`` (peak) of this process, from /proc/self/status.

    ``VmHWM`` belongs to the process's own address space, so unlike ``getrusage``'s
    ``ru_maxrss`` (kept across fork and exec) it does not include the parent's size at spawn.
    """
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"{field} not found in /proc/self/status")


def worker(source: str, path: Path, splits: int) -> dict[str, Any]:
    """Run in a fresh process: parse and analyse one file, report times and peak memory."""
    sys.path.insert(0, str(REPO_ROOT))
    from service.core.analysis import analyze, ratings_from_rows, read_responses_csv

    baseline = 0
    if source == "rows":
        with path.open(newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
        baseline = memory_status_bytes("VmRSS")
        started, cpu_started = time.perf_counter(), time.process_time()
        table = ratings_from_rows(rows)
    else:
        baseline = memory_status_bytes("VmRSS")
        started, cpu_started = time.perf_counter(), time.process_time()
        table = read_responses_csv(path)
    parsed, cpu_parsed = time.perf_counter(), time.process_time()
    result = analyze(table, splits=splits, seed=0)
    finished, cpu_finished = time.perf_counter(), time.process_time()
    peak = memory_status_bytes("VmHWM")
    return {
        "source": source,
        "ratings": table.n_answers,
        "gaits": result.n_gaits,
        "participants": result.n_participants,
        "parse_s": parsed - started,
        "analyse_s": finished - parsed,
        "total_s": finished - started,
        # CPU seconds of this process: less sensitive than wall time to a loaded machine.
        "parse_cpu_s": cpu_parsed - cpu_started,
        "analyse_cpu_s": cpu_finished - cpu_parsed,
        "total_cpu_s": cpu_finished - cpu_started,
        "peak_rss_mb": peak / 2**20,
        "baseline_rss_mb": baseline / 2**20,
        "peak_above_baseline_mb": (peak - baseline) / 2**20,
        "error_percent": result.split_half.error_percent if result.split_half else float("nan"),
    }


def within_memory_goal(figures: dict[str, Any]) -> bool:
    # For in-memory rows the input itself is not the analysis' memory: count what it adds.
    key = "peak_above_baseline_mb" if figures["source"] == "rows" else "peak_rss_mb"
    return float(figures[key]) < GOAL_BYTES / 2**20


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--splits", type=int, default=100)
    parser.add_argument("--worker", nargs=2, metavar=("SOURCE", "PATH"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker[0], Path(args.worker[1]), args.splits)))
        return 0

    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="demeanor-bench-") as tmp:
        for size in args.sizes:
            path = Path(tmp) / f"responses_{size}.csv"
            write_csv(path, generate_rows(size))
            for source in ("csv", "rows"):
                done = subprocess.run(
                    [sys.executable, __file__, "--splits", str(args.splits),
                     "--worker", source, str(path)],
                    check=True, capture_output=True, text=True, cwd=REPO_ROOT,
                )  # fmt: skip
                figures = json.loads(done.stdout.strip().splitlines()[-1])
                figures["file_mb"] = path.stat().st_size / 2**20
                results.append(figures)
                print(
                    f"{source:>4} {figures['ratings']:>9,} ratings:"
                    f" parse {figures['parse_s']:6.2f} s"
                    f"  analyse {figures['analyse_s']:6.2f} s  total {figures['total_s']:6.2f} s"
                    f"  ({1e6 * figures['total_s'] / figures['ratings']:.2f} us/rating;"
                    f" CPU {figures['total_cpu_s']:.2f} s)"
                    f"  peak RSS {figures['peak_rss_mb']:7.1f} MiB"
                    f" ({figures['peak_above_baseline_mb']:.1f} above the input)",
                    flush=True,
                )
    growth: dict[str, list[float]] = {}
    for source in ("csv", "rows"):
        per = [r["total_s"] / r["ratings"] for r in results if r["source"] == source]
        growth[source] = [b / a for a, b in itertools.pairwise(per)]
        print(f"{source}: time-per-rating ratio between consecutive sizes {growth[source]}")
    largest = [r for r in results if r["ratings"] == max(x["ratings"] for x in results)]
    csv_largest = next(r for r in largest if r["source"] == "csv")
    summary = {
        "benchmark": "analysis_scale",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, load average {os.getloadavg()[0]:.1f}",
        "splits": args.splits,
        "results": results,
        "time_per_rating_growth": growth,
        "largest_csv_total_s": csv_largest["total_s"],
        "largest_csv_peak_rss_mb": csv_largest["peak_rss_mb"],
        "goal_met": all(
            float(r["total_s"]) < GOAL_SECONDS and within_memory_goal(r) for r in largest
        ),
        # The same goal on CPU seconds, for runs on a machine shared with other work.
        "goal_met_cpu": all(
            float(r["total_cpu_s"]) < GOAL_SECONDS and within_memory_goal(r) for r in largest
        ),
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
