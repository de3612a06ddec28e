"""``demeanor features PATH... [--format json|csv] [--skeleton ...] [--units ...]``.

Prints the 29 gait features of METHOD.md section 3 for each gait file (folders are expanded to
their .bvh, .npy, .json and .csv files, sorted). JSON: a list of
``{"file", "fps", "frames", "features": {NAME: value}}``; CSV: ``file,fps,frames`` and the 29
feature columns, text cells neutralised against spreadsheet formulas. No database is needed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from service.commands.gait_options import add_gait_file_arguments, cleanup_from_args
from service.core.gait.cleanup import CleanupOptions, leading_calibration_frames
from service.core.gait.features import FEATURE_NAMES, compute_features_many
from service.core.gait.gait import Gait
from service.core.gait.loading import expand_gait_paths, load_gait
from service.csv_safety import write_csv

__all__ = ["calibration_warning", "features_rows", "register", "run"]


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "features",
        help="print the 29 gait features of each gait file",
        description=(
            "Compute the paper's 29 gait features (METHOD.md section 3) of each gait: BVH files, "
            "joint arrays (.npy, .json, .csv) or folders of them."
        ),
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="gait files or folders")
    parser.add_argument("--format", choices=("json", "csv"), default="json")
    add_gait_file_arguments(parser)
    parser.add_argument("-o", "--output", type=Path, default=None, help="write to FILE")
    parser.set_defaults(func=run)


def _load(file: Path, args: argparse.Namespace, cleanup: CleanupOptions | None) -> Gait:
    options: dict[str, Any] = {"skeleton": args.skeleton, "units": args.units}
    if cleanup is not None:
        options["cleanup"] = cleanup
    if args.fps is not None and file.suffix.lower() != ".bvh":
        options["fps"] = args.fps
    try:
        return load_gait(file, **options)
    except (ValueError, OSError) as exc:
        message = str(exc)
        if str(file) in message:
            raise
        raise type(exc)(f"{file}: {message}") from exc


def _require_finite(files: list[Path], gaits: list[Gait], matrix: NDArray[np.float64]) -> None:
    """Raise ValueError naming the first file and feature that is not finite (the /classify
    check): such coordinates are far beyond a walk in metres."""
    bad = ~np.isfinite(matrix)
    if bad.any():
        row, column = (int(k) for k in np.argwhere(bad)[0])
        extent = float(np.abs(gaits[row].frames).max())
        raise ValueError(
            f"{files[row]}: feature {FEATURE_NAMES[column]} is not finite (coordinates reach "
            f"{extent:.3g}); expected a walk with joint positions in metres (check --units)"
        )


def calibration_warning(file: Path | str, gait: Gait) -> str | None:
    """A warning when ``gait`` begins with calibration frames (a T-pose or a jump of the root,
    ``leading_calibration_frames``), which the paper's features keep unless --drop-tpose is
    given; None for a clip that starts walking. For every command that loads gait files."""
    n = leading_calibration_frames(gait.frames, gait.fps)
    if n <= 0:
        return None
    return (
        f"{file}: the first {n} frame(s) look like a calibration pose (a T-pose or a jump of "
        "the root) and distort speed, acceleration and jerk; --drop-tpose drops them"
    )


def _warn_calibration_frames(files: list[Path], gaits: list[Gait], command: str) -> None:
    for file, gait in zip(files, gaits, strict=True):
        message = calibration_warning(file, gait)
        if message is not None:
            print(f"demeanor {command}: warning: {message}", file=sys.stderr)


def features_rows(
    paths: list[str], args: argparse.Namespace
) -> list[tuple[str, Gait, dict[str, float]]]:
    """(file, gait, features) for every gait file under ``paths``, in the expanded order."""
    files = expand_gait_paths(paths)
    if not files:
        raise ValueError(f"no gait files (.bvh .npy .json .csv) found in {', '.join(paths)}")
    cleanup = cleanup_from_args(args)
    gaits = [_load(file, args, cleanup) for file in files]
    # Overflow is reported below, naming the file and feature, not as numpy warnings.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        matrix = compute_features_many(gaits)
        _require_finite(files, gaits, matrix)
        if not args.drop_tpose:
            _warn_calibration_frames(files, gaits, getattr(args, "command", "features"))
    return [
        (str(file), gait, dict(zip(FEATURE_NAMES, row.tolist(), strict=True)))
        for file, gait, row in zip(files, gaits, matrix, strict=True)
    ]


def _write(out: IO[str], fmt: str, rows: list[tuple[str, Gait, dict[str, float]]]) -> None:
    if fmt == "json":
        payload = [
            {"file": file, "fps": gait.fps, "frames": gait.n_frames, "features": features}
            for file, gait, features in rows
        ]
        out.write(json.dumps(payload, indent=2, allow_nan=False) + "\n")
        return
    columns = ["file", "fps", "frames", *FEATURE_NAMES]
    write_csv(
        out,
        columns,
        (
            {"file": file, "fps": gait.fps, "frames": gait.n_frames, **features}
            for file, gait, features in rows
        ),
    )


def run(args: argparse.Namespace) -> int:
    rows = features_rows(args.paths, args)
    if args.output is None:
        _write(sys.stdout, args.format, rows)
    else:
        with args.output.open("w", encoding="utf-8", newline="") as handle:
            _write(handle, args.format, rows)
    return 0
