"""Benchmark: the 29 gait features per second on one core, against a floor measured in the same run.

Run from the repository root after install::

    python benchmarks/features.py [--quick]

Times are CPU seconds of this single-threaded process (``time.process_time``), best of several
rounds, so that other work on a shared machine does not count.

Three workloads: 300-frame synthetic gaits (30 fps), 1,200-frame synthetic gaits (120 fps) and
every BVH clip in ../shared/data (parse + features). The floor is what any implementation must
do: the three successive finite differences (np.diff three times) of the same frame arrays,
one gait at a time (the strict floor, used for the goal); for comparison also on the stacked
batches the batched features work on. Features and floor are timed alternately, best of
several rounds, so a busy machine slows both alike. Goal (issue 2): >= 2,000 gaits/s for
300-frame gaits and features time / floor time <= 5. The per-frame arithmetic is compiled by
numba on first use (or loaded from its on-disk cache); that one-off cost is timed separately
(wall clock of the process's first feature vector) and excluded from the rates. The last line
printed is one JSON object of the figures.
"""

from __future__ import annotations

import os

# One core: numpy's BLAS/OpenMP pools are fixed when numpy is first imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.core.gait import (  # noqa: E402
    Gait,
    compute_features,
    compute_features_many,
    load_gait,
    random_walker_params,
    synthesize_walk,
)

SHARED_DATA = Path(os.environ.get("DEMEANOR_SHARED_DATA", REPO.parent / "shared" / "data"))
GOAL_GAITS_PER_S = 2000.0
GOAL_RATIO = 5.0


def floor(gaits: Sequence[Gait]) -> None:
    """The strict floor: np.diff three times on each gait's own (T, 16, 3) array."""
    for gait in gaits:
        np.diff(np.diff(np.diff(gait.frames, axis=0), axis=0), axis=0)


def floor_batched(gaits: Sequence[Gait]) -> None:
    """The same differences on the stacked batches ``compute_features_many`` works on (the
    gaits assembled into (n, T, 16, 3) arrays of about 4,800 frames, then np.diff three times).
    Reported for comparison; the goal is judged against the strict ``floor``."""
    size = max(1, 4800 // gaits[0].n_frames)
    for start in range(0, len(gaits), size):
        batch = np.stack([g.frames for g in gaits[start : start + size]])
        np.diff(np.diff(np.diff(batch, axis=1), axis=1), axis=1)


def alternate_best(
    tasks: dict[str, Callable[[], object]], rounds: int
) -> dict[str, float]:
    """Best CPU time of each task over ``rounds`` rounds, the tasks run in turn each round.

    CPU time of this (single-threaded) process, not wall time: on a machine shared with other
    work, time spent waiting for the CPU is not the code's cost, and it would penalise the long
    tasks more than the short floor.
    """
    best = dict.fromkeys(tasks, float("inf"))
    for _ in range(rounds):
        for name, task in tasks.items():
            start = time.process_time()
            task()
            best[name] = min(best[name], time.process_time() - start)
    return best


def synthetic(n_gaits: int, n_frames: int, fps: float) -> list[Gait]:
    rng = np.random.default_rng(20261212)
    gaits = []
    for i in range(n_gaits):
        params = dataclasses.replace(random_walker_params(rng), noise_sd=0.003)
        gaits.append(synthesize_walk(params, n_frames=n_frames, fps=fps, seed=i))
    return gaits


def bench_synthetic(label: str, gaits: list[Gait], rounds: int) -> dict[str, float]:
    times = alternate_best(
        {
            "batched": lambda: compute_features_many(gaits),
            "one_by_one": lambda: [compute_features(g) for g in gaits],
            "floor": lambda: floor(gaits),
            "floor_batched": lambda: floor_batched(gaits),
        },
        rounds,
    )
    n = len(gaits)
    out = {
        "gaits": n,
        "frames": gaits[0].n_frames,
        "gaits_per_s": n / times["batched"],
        "gaits_per_s_one_by_one": n / times["one_by_one"],
        "floor_gaits_per_s": n / times["floor"],
        "ratio": times["batched"] / times["floor"],
        "ratio_one_by_one": times["one_by_one"] / times["floor"],
        "ratio_to_batched_floor": times["batched"] / times["floor_batched"],
    }
    print(
        f"{label}: {out['gaits_per_s']:,.0f} gaits/s batched "
        f"({out['gaits_per_s_one_by_one']:,.0f} one by one); floor {out['floor_gaits_per_s']:,.0f}"
        f" gaits/s; features/floor = {out['ratio']:.2f} (one by one {out['ratio_one_by_one']:.2f};"
        f" batched against the floor on the same stacked batches "
        f"{out['ratio_to_batched_floor']:.2f})"
    )
    return out


def bench_shared_data(rounds: int) -> dict[str, float] | None:
    files = sorted(SHARED_DATA.rglob("*.bvh")) if SHARED_DATA.is_dir() else []
    if not files:
        print(f"shared data: not found at {SHARED_DATA}; skipped")
        return None
    gaits = [load_gait(f) for f in files]
    times = alternate_best(
        {
            "parse": lambda: [load_gait(f) for f in files],
            "features": lambda: compute_features_many(gaits),
            "floor": lambda: floor(gaits),
        },
        rounds,
    )
    frames = sum(g.n_frames for g in gaits)
    out = {
        "gaits": len(gaits),
        "frames": frames,
        "parse_s": times["parse"],
        "features_s": times["features"],
        "gaits_per_s": len(gaits) / (times["parse"] + times["features"]),
        "features_frames_per_s": frames / times["features"],
        "ratio": times["features"] / times["floor"],
    }
    print(
        f"shared data ({len(gaits)} BVH clips, {frames:,} frames): parse {times['parse']:.3f} s + "
        f"features {times['features']:.4f} s = {out['gaits_per_s']:,.1f} gaits/s; "
        f"features/floor = {out['ratio']:.2f}"
    )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer gaits and rounds")
    args = parser.parse_args(argv)
    rounds = 3 if args.quick else 9
    # The first feature vector of the process: numba's import plus compilation or cache load.
    start = time.perf_counter()
    compute_features(synthesize_walk(n_frames=300, fps=30.0))
    first_call_s = time.perf_counter() - start
    n300, n1200 = (128, 32) if args.quick else (512, 128)
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
        f"{os.cpu_count()} logical CPUs (running on one thread), "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    print(f"first feature vector of the process (compile or cache load): {first_call_s:.2f} s")
    figures: dict[str, object] = {
        "benchmark": "features",
        "load_average_1min": os.getloadavg()[0],
        "python": platform.python_version(),
        "numpy": np.__version__,
        "first_call_s": first_call_s,
        "synthetic_300": bench_synthetic("300-frame gaits", synthetic(n300, 300, 30.0), rounds),
        "synthetic_1200": bench_synthetic(
            "1,200-frame gaits", synthetic(n1200, 1200, 120.0), rounds
        ),
        "shared_data": bench_shared_data(max(2, rounds // 3)),
    }
    s300 = figures["synthetic_300"]
    assert isinstance(s300, dict)
    met = s300["gaits_per_s"] >= GOAL_GAITS_PER_S and s300["ratio"] <= GOAL_RATIO
    figures["goal"] = {
        "gaits_per_s_300": GOAL_GAITS_PER_S,
        "max_ratio": GOAL_RATIO,
        "met": bool(met),
    }
    print(
        f"goal (>= {GOAL_GAITS_PER_S:,.0f} gaits/s at 300 frames, <= {GOAL_RATIO:g}x floor): "
        f"{'met' if met else 'NOT met'}"
    )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
