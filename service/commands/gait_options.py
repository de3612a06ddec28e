"""The gait-file options shared by ``features``, ``classify`` and ``import``.

One definition of ``--skeleton``, ``--units``, ``--fps`` and the clean-up flags, so the three
commands read gait files the same way and say the same thing about bad values.
"""

from __future__ import annotations

import argparse
from typing import Any

from service.core.gait.cleanup import CleanupOptions

__all__ = ["add_gait_file_arguments", "cleanup_from_args", "parse_units", "positive_number"]


def parse_units(text: str) -> str | float:
    """``auto``/``m``/``cm``/``in``/... stay names; a number is metres per unit."""
    try:
        factor = float(text)
    except ValueError:
        return text
    if not 0 < factor < float("inf"):
        raise argparse.ArgumentTypeError(
            f"{text!r}: a factor must be a positive, finite number of metres per unit"
        )
    return factor


def positive_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive, finite number")
    return value


def add_gait_file_arguments(parser: Any) -> None:
    """Add --skeleton, --units, --fps, --drop-tpose, --trim-straight and --smooth."""
    parser.add_argument(
        "--skeleton",
        default="auto",
        metavar="auto|NAME",
        help="BVH joint mapping: auto (default) or a preset name",
    )
    parser.add_argument(
        "--units",
        type=parse_units,
        default="auto",
        metavar="auto|m|cm|in|FACTOR",
        help="source units, or metres per unit (default auto)",
    )
    parser.add_argument(
        "--fps", type=positive_number, default=None, help="frame rate of joint arrays without one"
    )
    parser.add_argument(
        "--drop-tpose", action="store_true", help="clean-up: drop leading T-pose frames"
    )
    parser.add_argument(
        "--trim-straight",
        action="store_true",
        help="clean-up: keep only the longest straight walking stretch",
    )
    parser.add_argument(
        "--smooth",
        type=positive_number,
        default=None,
        metavar="SECONDS",
        help="clean-up: smooth positions over this window before differentiating",
    )


def cleanup_from_args(args: argparse.Namespace) -> CleanupOptions | None:
    """The clean-up the flags ask for, or None when every step is off (the paper's mode)."""
    if not (args.drop_tpose or args.trim_straight or args.smooth is not None):
        return None
    return CleanupOptions(
        drop_tpose=args.drop_tpose,
        trim_straight=args.trim_straight,
        smooth_window_s=args.smooth,
    )
