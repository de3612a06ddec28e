"""The ``demeanor`` command line.

Each subcommand lives in its own module under ``service.commands`` and exposes
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``. Expected errors
(``DemeanorError`` and ``ValueError`` from input validation) print one clear line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from service.errors import DemeanorError

__all__ = ["build_parser", "main"]

COMMAND_MODULES = (
    "service.commands.serve",
    "service.commands.import_gaits",
    "service.commands.features",
    "service.commands.analyze",
    "service.commands.train",
    "service.commands.classify",
    "service.commands.export",
    "service.commands.simulate",
    "service.commands.users",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="demeanor",
        description="Crowdsourced perception studies of gait and the dominance model.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module_name in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # a command not built yet is simply not offered
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (DemeanorError, ValueError, FileNotFoundError) as exc:
        print(f"demeanor {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
