"""Benchmark: this checkout's feature kernels against another checkout's, in one process.

Run from the repository root after install::

    git worktree add /tmp/before HEAD~1
    .venv/bin/python benchmarks/features_ab.py --compare-with /tmp/before

Server-level A/Bs (``classify.py --compare-with``) cannot resolve a change of 10-30 % of the
feature kernels on a shared 2-vCPU machine: the server's figure moves by more than that from
one run to the next. Here both revisions of ``service/core/gait/frame_kernels.py`` are loaded
into one process and timed alternately on the same gaits, so both see the same machine: for
each round, ``--calls`` calls of ``gait_features`` on one ``--frames``-frame gait at 30 fps,
the round's median per call; the figure is the median over ``--rounds`` rounds, and the ratio
this / compared. ``--pollute-bytes N`` touches an N-byte buffer between calls, as a server's
other work evicts the kernels' data from the caches.

The compared module is loaded from its file under another module name, with its imports
resolved in this checkout's package (so only kernel-internal changes are compared). numba's
disk cache is pointed at a temporary folder first: a cache entry names the module that wrote
it, and an entry left by the renamed copy would break that checkout's later processes. Both
modules therefore compile on start (about a minute). Before timing, the features of five
synthetic walks are compared: the largest relative difference is printed. The last line
printed is one JSON object of the figures.
"""

from __future__ import annotations

import os
import tempfile

# Before numba is imported: nothing of this run's compiled code stays behind.
os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="demeanor-features-ab-")

import argparse
import json
import platform
import shutil
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

from ab_support import alternated_medians, load_compared  # noqa: E402

from service.core.gait import frame_kernels  # noqa: E402
from service.core.gait.footstrikes import rule_parameters  # noqa: E402
from service.core.gait.synth import random_walker_params, synthesize_walk  # noqa: E402

KERNELS = Path("service/core/gait/frame_kernels.py")


def walks(n_frames: int, count: int = 5) -> list[np.ndarray]:
    """(1, T, 16, 3) read-only frames of ``count`` synthetic walks."""
    out = []
    for seed in range(count):
        gait = synthesize_walk(
            random_walker_params(np.random.default_rng(seed)), n_frames=n_frames, fps=30.0
        )
        frames = np.ascontiguousarray(gait.frames[None])
        frames.flags.writeable = False
        out.append(frames)
    return out


def largest_difference(modules: dict[str, ModuleType], gaits: list[np.ndarray]) -> float:
    """The largest relative difference between the two revisions' features on ``gaits``."""
    params = rule_parameters(30.0, gaits[0].shape[1])
    worst = 0.0
    for frames in gaits:
        ours, theirs = (m.gait_features(frames, 30.0, params)[0] for m in modules.values())
        scale = np.maximum(np.abs(theirs), np.finfo(float).tiny)
        worst = max(worst, float(np.max(np.abs(ours - theirs) / scale)))
    return worst


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--compare-with", type=Path, required=True, metavar="CHECKOUT")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--calls", type=int, default=500, help="per module per round")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--pollute-bytes", type=int, default=0, metavar="N")
    args = parser.parse_args()
    if not (args.compare_with / KERNELS).is_file():
        parser.error(f"--compare-with {args.compare_with}: no {KERNELS} there")
    if min(args.rounds, args.calls, args.frames - 1) < 1:
        parser.error("--rounds and --calls must be positive, --frames at least 2")
    try:
        compared = load_compared(args.compare_with, KERNELS, "compared_frame_kernels")
        modules = {"this checkout": frame_kernels, "compared": compared}
        gaits = walks(args.frames)
        started = time.perf_counter()
        difference = largest_difference(modules, gaits)  # also compiles both
        compile_s = time.perf_counter() - started
        frames = gaits[0]
        params = rule_parameters(30.0, frames.shape[1])
        junk = np.ones(max(args.pollute_bytes // 8, 1))

        def pollute() -> None:
            junk[::8] += 1.0  # one write per cache line

        medians = alternated_medians(
            modules,
            lambda module: module.gait_features(frames, 30.0, params),
            rounds=args.rounds,
            calls=args.calls,
            between=pollute if args.pollute_bytes else None,
        )
    finally:
        shutil.rmtree(os.environ["NUMBA_CACHE_DIR"], ignore_errors=True)
    ours = float(np.median(medians["this checkout"]))
    theirs = float(np.median(medians["compared"]))
    print(
        f"gait_features of one {args.frames}-frame gait, {args.rounds} rounds x {args.calls} "
        f"calls, modules alternating (compiled in {compile_s:.0f} s); load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    print(f"  this checkout: {ours:8.1f} us per call (median of the rounds' medians)")
    print(f"  compared:      {theirs:8.1f} us per call ({args.compare_with})")
    print(f"  ratio this / compared: {ours / theirs:.3f}; largest relative difference of the "
          f"features: {difference:.2e}")  # fmt: skip
    figures: dict[str, Any] = {
        "benchmark": "features_ab",
        "compared": str(args.compare_with),
        "frames": args.frames,
        "rounds": args.rounds,
        "calls": args.calls,
        "pollute_bytes": args.pollute_bytes,
        "us_per_call": {"this": ours, "compared": theirs},
        "round_medians_us": medians,
        "ratio": ours / theirs,
        "largest_relative_difference": difference,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_avg_1m": os.getloadavg()[0],
        },
    }
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
