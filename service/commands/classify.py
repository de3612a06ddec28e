"""``demeanor classify PATH... [--format json|csv]``: dominance levels with the active model.

Offline: reads the active model version from the database (no server needed) and classifies
each gait file (BVH, joint arrays, or folders of them), read by the same importer as
``demeanor import`` and featurised as in ``demeanor features``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import IO, Any

import numpy as np

from service.commands.gait_options import add_gait_file_arguments

__all__ = ["classify_rows", "register", "run"]

_LEVELS = ("HS", "S", "N", "D", "HD")
CSV_COLUMNS = (
    "file",
    "level",
    "level3",
    *(f"p_{level}" for level in _LEVELS),
    "score",
    "model_id",
)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "classify",
        help="predict the dominance level of each gait with the active model",
        description=(
            "Classify gait files (BVH, .npy, .json, .csv, or folders of them) with the active "
            "model version of the database: the five-level and three-level dominance, the "
            "probability of each level and the continuous score."
        ),
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="gait files or folders")
    parser.add_argument("--format", choices=("json", "csv"), default="json")
    add_gait_file_arguments(parser)
    parser.add_argument("-o", "--output", type=Path, default=None, help="write to FILE")
    parser.set_defaults(func=run)


def classify_rows(paths: list[str], args: argparse.Namespace) -> list[dict[str, Any]]:
    """One answer per gait file (the /classify answer plus ``file``), in the expanded order."""
    from service.commands.features import features_rows
    from service.config import get_settings
    from service.core.gait.features import FEATURE_NAMES
    from service.db.engine import make_engine, make_sessionmaker
    from service.modeling.gait_minimum import CLASSIFY_MINIMUM
    from service.modeling.serving import ActiveModelCache

    engine = make_engine(get_settings().database_url)
    try:
        model = ActiveModelCache(make_sessionmaker(engine)).get()
    finally:
        engine.dispose()
    rows = features_rows(paths, args)
    for file, gait, _ in rows:
        CLASSIFY_MINIMUM.check(gait.n_frames, gait.fps, what=f"file {file!r}")
    matrix = np.array([[features[name] for name in FEATURE_NAMES] for _, _, features in rows])
    answers = model.classify_features(matrix)
    info = model.info()
    return [
        {"file": file, **answer, "model": info}
        for (file, _, _), answer in zip(rows, answers, strict=True)
    ]


def _write(out: IO[str], fmt: str, answers: list[dict[str, Any]]) -> None:
    if fmt == "json":
        out.write(json.dumps(answers, indent=2, allow_nan=False) + "\n")
        return
    from service.csv_safety import write_csv

    write_csv(
        out,
        CSV_COLUMNS,
        (
            {
                "file": a["file"],
                "level": a["level"],
                "level3": a["level3"],
                **{f"p_{level}": a["probabilities"][level] for level in _LEVELS},
                "score": a["score"],
                "model_id": a["model"]["id"],
            }
            for a in answers
        ),
    )


def run(args: argparse.Namespace) -> int:
    answers = classify_rows(list(args.paths), args)
    if args.format == "csv":  # the JSON answers carry them; a CSV row has no room for a list
        for answer in answers:
            for warning in answer["warnings"]:
                print(f"demeanor classify: warning: {answer['file']}: {warning}", file=sys.stderr)
    if args.output is None:
        _write(sys.stdout, args.format, answers)
        sys.stdout.flush()
    else:
        with args.output.open("w", encoding="utf-8", newline="") as out:
            _write(out, args.format, answers)
        print(f"wrote {len(answers)} classifications to {args.output}", file=sys.stderr)
    return 0
