"""Benchmark: this checkout's JSON joints scanner against another checkout's, in one process.

Run from the repository root after install::

    git worktree add /tmp/before HEAD~1
    .venv/bin/python benchmarks/scanner_ab.py --compare-with /tmp/before

``service/modeling/joint_scanner.py`` reads the ``joints`` array of a /classify JSON body.
Both revisions are loaded into one process and called alternately on the same bodies, so
both see the same machine (``classify.py --compare-with`` measures the whole server, which
moves by more than a change of the scanner alone). Bodies: ``benchmarks/classify.py``'s
300-frame gait with 5 decimals (what that benchmark sends), with full float64 precision,
indented with 3 decimals, and in millimetres with 2 decimals. For each body and round,
``--calls`` calls of ``scan_joints`` per module, the round's median; the figure is the median
over ``--rounds`` rounds, and the ratio this / compared. Before timing, the two revisions'
values are compared bit for bit.

The compared module is loaded from its file under another module name, with its imports
resolved in this checkout's package. numba's disk cache is pointed at a temporary folder first,
so that neither module leaves cache entries behind; both compile on start. The last line
printed is one JSON object of the figures.
"""

from __future__ import annotations

import os
import tempfile

# Before numba is imported: nothing of this run's compiled code stays behind.
os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="demeanor-scanner-ab-")

import argparse
import json
import platform
import shutil
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import orjson

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

from ab_support import alternated_medians, load_compared  # noqa: E402
from classify import gait_body, gait_frames  # noqa: E402

from service.modeling import joint_scanner  # noqa: E402

SCANNER = Path("service/modeling/joint_scanner.py")
_JOINTS = b'"joints":'


def bodies(n_frames: int) -> dict[str, bytes]:
    frames = gait_frames(n_frames)
    indented = {"fps": 30.0, "joints": np.round(frames, 3).tolist()}
    return {
        "5 decimals (classify.py's body)": gait_body(frames, 5),
        "full precision": gait_body(frames, None),
        "indented, 3 decimals": json.dumps(indented, indent=1).encode(),
        "millimetres, 2 decimals": orjson.dumps(
            {"fps": 30.0, "joints": np.round(frames * 1000, 2).tolist(), "units": "mm"}
        ),
    }


def joints_start(body: bytes) -> int:
    start = body.index(_JOINTS) + len(_JOINTS)
    return start + len(body[start : start + 16]) - len(body[start : start + 16].lstrip())


def same_values(modules: dict[str, ModuleType], body: bytes) -> bool:
    """Whether both revisions read the body alike: the same frames bit for bit, or both
    leave it to numpy's parser (frames None)."""
    start = joints_start(body)
    scans = [module.scan_joints(body, start) for module in modules.values()]
    if any(scan is None for scan in scans):
        return all(scan is None for scan in scans)
    ours, theirs = (scan.frames for scan in scans)
    if ours is None or theirs is None:
        return ours is None and theirs is None
    return bool(np.array_equal(ours.view(np.int64), theirs.view(np.int64)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--compare-with", type=Path, required=True, metavar="CHECKOUT")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--calls", type=int, default=100, help="per module per round and body")
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    if not (args.compare_with / SCANNER).is_file():
        parser.error(f"--compare-with {args.compare_with}: no {SCANNER} there")
    if min(args.rounds, args.calls, args.frames) < 1:
        parser.error("--rounds, --calls and --frames must be positive")
    results: dict[str, Any] = {}
    try:
        compared = load_compared(args.compare_with, SCANNER, "compared_joint_scanner")
        modules = {"this": joint_scanner, "compared": compared}
        for name, body in bodies(args.frames).items():
            same = same_values(modules, body)  # also compiles both
            start = joints_start(body)
            medians = alternated_medians(
                modules,
                lambda module, body=body, start=start: module.scan_joints(body, start),
                rounds=args.rounds,
                calls=args.calls,
            )
            ours, theirs = (float(np.median(medians[m])) for m in ("this", "compared"))
            results[name] = {
                "bytes": len(body),
                "us_per_call": {"this": ours, "compared": theirs},
                "ratio": ours / theirs,
                "same_values": same,
                "round_medians_us": medians,
            }
    finally:
        shutil.rmtree(os.environ["NUMBA_CACHE_DIR"], ignore_errors=True)
    print(
        f"scan_joints, {args.frames}-frame gait, {args.rounds} rounds x {args.calls} calls per "
        f"body, modules alternating; load average {os.getloadavg()[0]:.2f}"
    )
    for name, result in results.items():
        print(
            f"  {name:32s} {result['bytes']:>8,} B  this {result['us_per_call']['this']:7.1f} us"
            f"  compared {result['us_per_call']['compared']:7.1f} us  ratio "
            f"{result['ratio']:.3f}  same values: {'yes' if result['same_values'] else 'NO'}"
        )
    figures = {
        "benchmark": "scanner_ab",
        "compared": str(args.compare_with),
        "frames": args.frames,
        "rounds": args.rounds,
        "calls": args.calls,
        "bodies": results,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_avg_1m": os.getloadavg()[0],
        },
    }
    print(json.dumps(figures))
    return 0 if all(result["same_values"] for result in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
