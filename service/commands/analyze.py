"""``demeanor analyze``: the perception analysis of METHOD.md section 2, from a study or a CSV."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from service.core.analysis import (
    WEIGHT_MODES,
    ExclusionRules,
    RatingsTable,
    analyze,
    ratings_from_rows,
    read_responses_csv,
    render_markdown,
)

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "analyze",
        help="the perception analysis: reliability, correlations, PCA, dominance labels",
        description=(
            "Split-half reliability, adjective correlations, PCA of the per-gait means, "
            "dominance scores and levels (METHOD.md section 2), from a study's responses or a "
            "responses CSV (long or wide form)."
        ),
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--study", metavar="SLUG", help="analyse the responses of this study")
    source.add_argument(
        "--responses", metavar="FILE.csv", help="analyse a responses CSV (long or wide form)"
    )
    parser.add_argument(
        "--splits", type=int, default=100, metavar="K", help="random split-halves (default 100)"
    )
    parser.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the splits (default 0)"
    )
    parser.add_argument(
        "--weights",
        choices=WEIGHT_MODES,
        default="pca",
        help="score weights: this study's first principal component or the paper's (default pca)",
    )
    parser.add_argument("--format", choices=("json", "markdown"), default="json")
    parser.add_argument(
        "--min-watched-ms",
        type=float,
        default=ExclusionRules().min_watched_ms,
        metavar="MS",
        help="answers after watching less than MS milliseconds are too fast (default %(default)s)",
    )
    parser.add_argument(
        "--no-exclusions",
        action="store_true",
        help="keep every rating (attention-check trials are still never analysed)",
    )
    parser.set_defaults(func=run)


def _study_table(slug: str) -> tuple[RatingsTable, dict[str, str]]:
    """The study's ratings, and every gait it shows (id -> dataset), rated or not."""
    # Imported here so that analysing a CSV never needs the database layer.
    from sqlalchemy import select

    from service.config import get_settings
    from service.db.engine import make_sessionmaker, session_scope
    from service.db.models.study import Dataset, Stimulus
    from service.db.repositories.exports import iter_response_rows
    from service.db.repositories.study import require_study
    from service.db.schema_check import open_existing_database

    engine = open_existing_database(get_settings().database_url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            study = require_study(session, slug)
            stimuli = session.execute(
                select(Stimulus.gait_id, Dataset.name)
                .join(Dataset, Dataset.id == Stimulus.dataset_id)
                .where(Stimulus.study_id == study.id)
            )
            expected = {str(gait_id): str(dataset) for gait_id, dataset in stimuli}
            table = ratings_from_rows(iter_response_rows(session, slug), source=f"study {slug!r}")
            return table, expected
    finally:
        engine.dispose()


def run(args: argparse.Namespace) -> int:
    if args.splits < 1:
        raise ValueError(f"--splits is {args.splits}; expected at least 1")
    if args.no_exclusions:
        rules = ExclusionRules.none()
    else:
        rules = ExclusionRules(min_watched_ms=args.min_watched_ms)
    expected: dict[str, str] | None = None
    if args.study is not None:
        table, expected = _study_table(args.study)
    else:
        table = read_responses_csv(args.responses)
    result = analyze(
        table,
        splits=args.splits,
        seed=args.seed,
        weights=args.weights,
        rules=rules,
        expected_gaits=expected,
    )
    for warning in result.warnings:
        print(f"demeanor analyze: warning: {warning}", file=sys.stderr)
    if args.format == "json":
        print(json.dumps(result.to_json(), indent=2, allow_nan=False))
    else:
        sys.stdout.write(render_markdown(result))
    return 0
