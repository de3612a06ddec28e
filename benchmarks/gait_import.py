"""Benchmark: importing the shared BVH walks (parse, forward kinematics, mapping, units).

For every BVH file in ../shared/data, best of ``--repeats`` runs of

* ``parse``: ``read_bvh(path)`` (text to joints and the motion array);
* ``fk``: ``motion.world_positions(all joints)``, the whole skeleton, End Sites included;
* ``load``: ``load_gait(path)``, the whole import to a 16-joint Gait in metres (parse, preset
  detection, FK of the 16 joints and their ancestors only, units, validation).

Figures: total seconds over the set, frames per second, and the largest file (a 100STYLE take,
~5,000 frames x 23 joints) on its own. One core, wall time (``time.perf_counter``).

Run from the repository root: ``.venv/bin/python benchmarks/gait_import.py [--repeats R]``.
The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from service.core.gait.bvh import read_bvh  # noqa: E402
from service.core.gait.loading import load_gait  # noqa: E402

SHARED_DATA = Path(os.environ.get("DEMEANOR_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))


def _best(fn: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    files = sorted(SHARED_DATA.rglob("*.bvh"))
    if not files:
        print(f"no BVH files under {SHARED_DATA}", file=sys.stderr)
        return 1
    totals = {"parse": 0.0, "fk": 0.0, "load": 0.0}
    frames = 0
    largest = max(files, key=lambda p: p.stat().st_size)
    largest_figures: dict[str, float] = {}
    for path in files:
        motion = read_bvh(path)
        frames += motion.n_frames
        timings = {
            "parse": _best(lambda p=path: read_bvh(p), args.repeats),
            "fk": _best(lambda m=motion: m.world_positions(), args.repeats),
            "load": _best(lambda p=path: load_gait(p), args.repeats),
        }
        for key, value in timings.items():
            totals[key] += value
        if path == largest:
            largest_figures = {
                "file": path.name,
                "frames": motion.n_frames,
                "joints": len(motion.joints),
                **{f"{key}_s": round(value, 5) for key, value in timings.items()},
            }
    figures = {
        "benchmark": "gait_import",
        "files": len(files),
        "frames": frames,
        **{f"{key}_total_s": round(value, 4) for key, value in totals.items()},
        **{f"{key}_frames_per_s": round(frames / value) for key, value in totals.items()},
        "load_files_per_s": round(len(files) / totals["load"], 1),
        "largest": largest_figures,
        "python": platform.python_version(),
        "machine": f"{platform.machine()} {os.cpu_count()} cpu",
        "load_average_1min": round(os.getloadavg()[0], 2),
    }
    print(f"{len(files)} BVH files, {frames} frames, best of {args.repeats}")
    for key in totals:
        print(f"  {key:5s}: {totals[key]:.3f} s total, {frames / totals[key]:,.0f} frames/s")
    print(
        f"  largest ({largest_figures['file']}, {largest_figures['frames']} frames x "
        f"{largest_figures['joints']} joints): parse {largest_figures['parse_s']:.4f} s, "
        f"fk {largest_figures['fk_s']:.4f} s, load {largest_figures['load_s']:.4f} s"
    )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
