"""``demeanor train --study SLUG [--repeats R]``: the whole job, from ratings to an active model.

By default the job is written to the database, enqueued (so a crash of this process leaves it
to the workers and the reaper) and run right here, with a progress bar on stderr read from the
job row. ``--wait`` leaves the running to a worker (``demeanor serve``'s embedded consumer or
``python -m service.jobs.worker``) and only shows its progress; ``--detach`` prints the job id.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any, TextIO

from service.modeling.options import DEFAULT_REPEATS

__all__ = ["ProgressBar", "register", "run"]


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "train",
        help="analysis, labels, features, training, evaluation and activation of a new model",
        description=(
            "Run the training job for a study: the perception analysis, the dominance labels "
            "of each gait, the 29 features, the five- and three-level classifiers, their "
            "evaluation (10-fold cross-validation repeated R times, and across datasets), then "
            "store the new model version and make it the active one."
        ),
    )
    parser.add_argument("--study", required=True, metavar="SLUG", help="the study to learn from")
    parser.add_argument(
        "--repeats",
        type=int,
        default=DEFAULT_REPEATS,
        metavar="R",
        help="repeats of the 10-fold cross-validation (default %(default)s, the paper's)",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument(
        "--wait",
        action="store_true",
        help="let a running worker execute the job and show its progress",
    )
    mode.add_argument(
        "--detach", action="store_true", help="only enqueue the job and print its id"
    )
    parser.set_defaults(func=run)


class ProgressBar:
    """A plain-text progress bar on a stream; when it is not a terminal (a log file), one line
    per new message and per further tenth of the way."""

    def __init__(self, stream: TextIO, *, width: int = 30) -> None:
        self._stream = stream
        self._width = width
        self._tty = bool(getattr(stream, "isatty", lambda: False)())
        self._last: tuple[int, str] | None = None

    def update(self, fraction: float, message: str) -> None:
        percent = round(100 * min(max(fraction, 0.0), 1.0))
        if self._last == (percent, message):
            return
        if self._tty:
            filled = round(self._width * percent / 100)
            bar = "#" * filled + "." * (self._width - filled)
            self._stream.write(f"\r[{bar}] {percent:3d}%  {message[:60]:<60}")
        elif (
            self._last is None or self._last[1] != message or percent // 10 > self._last[0] // 10
        ):
            self._stream.write(f"[{percent:3d}%] {message}\n")
        self._stream.flush()
        self._last = (percent, message)

    def close(self) -> None:
        if self._tty and self._last is not None:
            self._stream.write("\n")
            self._stream.flush()


def run(args: argparse.Namespace) -> int:
    from service.config import get_settings
    from service.db.engine import make_engine, make_sessionmaker, session_scope
    from service.db.repositories import jobs as job_rows
    from service.db.repositories.labels import study_by_slug
    from service.jobs.handlers import TRAIN
    from service.jobs.system import job_system_from_settings

    if args.repeats < 1:
        raise ValueError(f"--repeats is {args.repeats}; expected a positive integer")
    settings = get_settings()
    engine = make_engine(settings.database_url)
    try:
        factory = make_sessionmaker(engine)
        with session_scope(factory, write=False) as session:
            study_by_slug(session, args.study)  # fail now, not inside the job
        system = job_system_from_settings(settings, factory)
        job_id = system.submit(
            TRAIN, {"study": args.study, "repeats": args.repeats, "seed": args.seed}
        )
        print(f"job {job_id}: train study {args.study!r}, {args.repeats} repeats", file=sys.stderr)
        if args.detach:
            print(job_id)
            return 0
        runner: threading.Thread | None = None
        if not args.wait:
            runner = threading.Thread(target=system.run_now, args=(job_id,), daemon=True)
            runner.start()
        bar = ProgressBar(sys.stderr)
        started = time.monotonic()
        hinted = False
        while True:
            with session_scope(factory, write=False) as session:
                job = job_rows.get_job(session, job_id)
            bar.update(job.progress, job.message)
            if job.status == "queued" and not hinted and time.monotonic() - started > 10:
                hinted = True
                print(
                    f"\njob {job_id} is still queued: is a worker running? (demeanor serve runs "
                    "one unless DEMEANOR_EMBEDDED_WORKER=false; or python -m "
                    "service.jobs.worker)",
                    file=sys.stderr,
                )
            if job.status in ("succeeded", "failed"):
                break
            time.sleep(0.2)
        bar.close()
        if runner is not None:
            runner.join()
        if job.status == "failed":
            print(f"demeanor train: job {job_id} failed: {job.error}", file=sys.stderr)
            return 1
        result = job.result or {}
        print(_summary(result, args.repeats))
        return 0
    finally:
        engine.dispose()


def _summary(result: dict[str, Any], repeats: int) -> str:
    def percent(value: Any) -> str:
        return "n/a" if value is None else f"{100 * float(value):.2f} %"

    return (
        f"model version {result.get('model_version_id')} is active: accuracy "
        f"{percent(result.get('accuracy5'))} (5 levels), {percent(result.get('accuracy3'))} "
        f"(3 levels), {result.get('n_train')} gaits, 10-fold CV x {repeats} repeats"
    )
