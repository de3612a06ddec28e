"""``demeanor export (responses|participants|...) --study SLUG [-o FILE]``: streamed CSV.

The kinds are ``service.exports.EXPORTERS`` (shared with the researcher's export routes); rows
are produced lazily, so a large study is written row by row. Text cells are neutralised against
spreadsheet formulas (``service.csv_safety``).
"""

from __future__ import annotations

import argparse
import sys
from itertools import chain
from pathlib import Path
from typing import Any

from service.config import get_settings
from service.csv_safety import write_csv
from service.db.engine import make_sessionmaker, session_scope
from service.db.schema_check import open_existing_database
from service.exports import EXPORTERS

__all__ = ["EXPORTERS", "export_csv", "register", "run"]

def export_csv(url: str, kind: str, slug: str, out: Any) -> int:
    """Write export ``kind`` of study ``slug`` as CSV to ``out``; returns the rows written.

    The database must already be migrated (``DatabaseNotReady`` otherwise, before anything is
    written, so a failed export never leaves a header-only file or output).
    """
    if kind not in EXPORTERS:
        raise ValueError(f"export kind {kind!r} is unknown; allowed: {sorted(EXPORTERS)}")
    engine = open_existing_database(url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            columns, rows = EXPORTERS[kind](session, slug)
            # Rows come lazily: take the first before the header, so that an unknown study
            # fails before anything is written.
            pending = iter(rows)
            first = next(pending, None)
            return write_csv(out, columns, pending if first is None else chain([first], pending))
    finally:
        engine.dispose()


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "export",
        help="CSV exports of a study (stdout by default)",
        description="Write a study's data as CSV, streamed row by row.",
    )
    parser.add_argument("kind", choices=sorted(EXPORTERS), help="what to export")
    parser.add_argument("--study", required=True, metavar="SLUG", help="the study's slug")
    parser.add_argument("-o", "--output", type=Path, metavar="FILE",
                        help="write to FILE instead of standard output")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    url = get_settings().database_url
    if args.output is None:
        count = export_csv(url, args.kind, args.study, sys.stdout)
        sys.stdout.flush()
    elif args.output.exists() and not args.output.is_file():  # a device or pipe: write through
        with args.output.open("w", encoding="utf-8", newline="") as out:
            count = export_csv(url, args.kind, args.study, out)
    else:
        # Written beside the target and renamed at the end: a failed export leaves no file.
        partial = args.output.with_name(f".{args.output.name}.partial")
        try:
            with partial.open("w", encoding="utf-8", newline="") as out:
                count = export_csv(url, args.kind, args.study, out)
            partial.replace(args.output)
        finally:
            partial.unlink(missing_ok=True)
        print(f"wrote {count} {args.kind} rows to {args.output}", file=sys.stderr)
    return 0
