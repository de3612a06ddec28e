"""``demeanor import PATH... --dataset NAME [--study SLUG] [--skeleton ...] [--units ...]``.

Loads each gait with the gait core (``load_gait``; folders are expanded to their .bvh, .npy,
.json and .csv files) and adds them as stimuli of dataset NAME of the study, in one unit of
work: every file loads and every gait id (the file name without suffix) is new in the study, or
nothing is added. A missing dataset is created with ``--subset-size`` gaits per participant; a
missing study is created as a draft (``--open`` opens it).

``--study`` may be left out only when the database already has the ``demo`` study: the gaits
then go there. Otherwise it is required, so a plain import never creates a draft ``demo`` that
would stop ``serve`` from seeding the real one. A dataset with fewer gaits than its subset size
is imported with a warning (each participant rates all of them until more are imported).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from service.commands.features import calibration_warning
from service.commands.gait_options import add_gait_file_arguments, cleanup_from_args
from service.config import get_settings
from service.core.gait.cleanup import CleanupOptions
from service.core.gait.gait import Gait
from service.core.gait.loading import expand_gait_paths, load_gait
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.migrate import migrate
from service.db.models.study import StudyStatus
from service.db.repositories.study import get_study
from service.studies.setup import (
    DEFAULT_SUBSET_SIZE,
    ImportReport,
    add_gaits,
    create_study,
    set_study_status,
)

__all__ = ["DEFAULT_STUDY", "import_gaits", "register", "resolve_study", "run"]

DEFAULT_STUDY = "demo"


def _load_all(
    paths: list[str],
    skeleton: str,
    units: str | float,
    fps: float | None,
    cleanup: CleanupOptions | None,
) -> list[tuple[str, Gait]]:
    files = expand_gait_paths(paths)
    if not files:
        raise ValueError(f"no gait files (.bvh .npy .json .csv) found in {paths}")
    loaded = []
    for file in files:
        options: dict[str, Any] = {"skeleton": skeleton, "units": units, "cleanup": cleanup}
        if fps is not None and file.suffix.lower() != ".bvh":
            options["fps"] = fps
        gait = load_gait(file, **options)
        if cleanup is None or not cleanup.drop_tpose:
            warning = calibration_warning(file, gait)
            if warning is not None:
                print(f"demeanor import: warning: {warning}", file=sys.stderr)
        loaded.append((Path(file).stem, gait))
    return loaded


def import_gaits(
    url: str,
    paths: list[str],
    *,
    dataset: str,
    study: str | None = None,
    skeleton: str = "auto",
    units: str | float = "auto",
    fps: float | None = None,
    subset_size: int = DEFAULT_SUBSET_SIZE,
    open_study: bool = False,
    cleanup: CleanupOptions | None = None,
) -> tuple[ImportReport, bool]:
    """Import gait files; returns the report and whether the study was created.

    ``study=None`` means the existing ``demo`` study (``resolve_study``).
    """
    gaits = _load_all(paths, skeleton, units, fps, cleanup)
    migrate(url)
    engine = make_engine(url)
    try:
        with session_scope(make_sessionmaker(engine)) as session:
            study = resolve_study(session, study)
            created = get_study(session, study) is None
            if created:
                create_study(session, slug=study, title=study)
            report = add_gaits(session, study, dataset, gaits, subset_size=subset_size)
            if open_study:
                set_study_status(session, study, StudyStatus.OPEN.value)
        return report, created
    finally:
        engine.dispose()


def resolve_study(session: Session, study: str | None) -> str:
    """``study``, or ``demo`` when omitted and the database has it; else a clear refusal."""
    if study is not None:
        return study
    if get_study(session, DEFAULT_STUDY) is None:
        raise ValueError(
            f"--study is required: the database has no study {DEFAULT_STUDY!r} to import into "
            "by default; name the study (a missing one is created as a draft)"
        )
    return DEFAULT_STUDY


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "import",
        help="add gaits (BVH files, folders, joint arrays) to a study as stimuli",
        description="Add gaits to a dataset of a study as stimuli.",
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="files or folders")
    parser.add_argument("--dataset", required=True, metavar="NAME",
                        help="dataset (block) to add to; created when missing")
    parser.add_argument("--study", default=None, metavar="SLUG",
                        help=f"study slug, created as a draft when missing; may be left out "
                        f"only when the {DEFAULT_STUDY!r} study exists (then the gaits go there)")
    add_gait_file_arguments(parser)
    parser.add_argument("--subset-size", type=int, default=DEFAULT_SUBSET_SIZE, metavar="N",
                        help=f"gaits per participant for a new dataset "
                        f"(default {DEFAULT_SUBSET_SIZE})")
    parser.add_argument("--open", action="store_true", dest="open_study",
                        help="open the study for participants after the import")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    report, created = import_gaits(
        get_settings().database_url,
        list(args.paths),
        dataset=args.dataset,
        study=args.study,
        skeleton=args.skeleton,
        units=args.units,
        fps=args.fps,
        subset_size=args.subset_size,
        open_study=args.open_study,
        cleanup=cleanup_from_args(args),
    )
    if created:
        state = "open" if args.open_study else "draft (pass --open to open it)"
        print(f"created study {report.study!r}, {state}", file=sys.stderr)
    if report.dataset_created:
        print(f"created dataset {report.dataset!r} ({args.subset_size} gaits per participant)",
              file=sys.stderr)
    print(f"added {len(report.added)} gaits to {report.study}/{report.dataset}: "
          + ", ".join(report.added))
    if report.short_dataset:
        # Allowed on purpose: a dataset can grow with later imports.
        print(f"warning: dataset {report.dataset!r} has {report.n_gaits} gaits but shows "
              f"{report.subset_size} per participant; each participant rates all "
              f"{report.n_gaits} until more are imported", file=sys.stderr)
    return 0
