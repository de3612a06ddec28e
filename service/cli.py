"""The ``demeanor`` command line.

Each subcommand lives in its own module under ``service.commands`` and exposes
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``. Expected errors
(``DemeanorError`` and ``ValueError`` from input validation) print one clear line and exit 2;
so do database-setup failures (an unparsable ``DEMEANOR_DATABASE_URL``, an unreachable server, a
database never migrated), with the URL's password hidden. A reader that closes the pipe early
(``demeanor export ... | head``) ends the command quietly with exit status 141, as SIGPIPE would.

A command that only reads an existing database sets ``requires_database=True`` in its parser's
defaults (or is listed in ``READS_EXISTING_DATABASE``): the database is checked before the command
runs, so a missing SQLite file is reported instead of being created empty.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from service.errors import DemeanorError

__all__ = ["COMMAND_MODULES", "EXIT_BROKEN_PIPE", "READS_EXISTING_DATABASE", "build_parser", "main"]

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

# Commands that need an already migrated database whatever their flags (``analyze`` only with
# --study, so it checks for itself). Checked here so that no command module has to remember.
READS_EXISTING_DATABASE = frozenset({"train", "classify", "export"})

# 128 + SIGPIPE: what a shell reports for a program the closed pipe stopped (as `yes | head`).
EXIT_BROKEN_PIPE = 141


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="demeanor",
        description="Crowdsourced perception studies of gait and the dominance model.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module_name in COMMAND_MODULES:
        # Every command module exists: failing to import one is a bug to see, not to hide.
        module = importlib.import_module(module_name)
        module.register(subparsers)
    for name in READS_EXISTING_DATABASE & set(subparsers.choices):
        subparsers.choices[name].set_defaults(requires_database=True)
    return parser


def _database_url() -> str:
    try:
        from service.config import get_settings

        return get_settings().database_url
    except Exception:  # the settings themselves are broken: name no URL rather than crash
        return "(unreadable settings)"


def _silence_stdout() -> None:
    # The Python documentation's recipe (signal module, "Note on SIGPIPE"): point stdout at
    # devnull so the interpreter's final flush does not raise BrokenPipeError once more.
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured in tests)
        pass


def _one_line(exc: Exception) -> str:
    """The message of ``exc``; a settings error (pydantic) as one line naming the variables."""
    from pydantic import ValidationError

    if not isinstance(exc, ValidationError) or exc.title != "Settings":
        return str(exc)
    problems = [
        f"DEMEANOR_{'_'.join(str(part) for part in error['loc']).upper()}: {error['msg']}"
        for error in exc.errors(include_url=False, include_input=False)
    ]
    return "invalid setting " + "; ".join(problems)


def _error(command: str, message: str) -> int:
    print(f"demeanor {command}: error: {message}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if getattr(args, "requires_database", False):
            from service.config import get_settings
            from service.db.schema_check import check_existing_database

            check_existing_database(get_settings().database_url)
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at exit
        return status
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except (DemeanorError, ValueError, FileNotFoundError) as exc:
        return _error(args.command, _one_line(exc))
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        from service.db.schema_check import explain_database_error

        message = explain_database_error(exc, _database_url())
        if message is None:
            raise
        return _error(args.command, message)


if __name__ == "__main__":
    sys.exit(main())
