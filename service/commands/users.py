"""``demeanor users``: researcher accounts and API tokens from the command line.

* ``demeanor users create EMAIL --role admin|researcher [--password-stdin]``: the password is
  asked twice at a prompt (never echoed, never an argument, so it stays out of shell history and
  ``ps``), or read from the first line of standard input with ``--password-stdin``.
* ``demeanor users token EMAIL [--name NAME]``: prints a new API token once, for
  ``Authorization: Bearer TOKEN``; only its SHA-256 digest is stored.

Both bring the database to the newest schema first (as ``serve`` does), so they work on a fresh
database too.
"""

from __future__ import annotations

import argparse
import getpass
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy.orm import Session

from service.accounts import create_user, issue_token
from service.config import get_settings
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.migrate import migrate
from service.db.models.auth import ROLES

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "users",
        help="researcher accounts and API tokens",
        description="Create researcher accounts and issue API tokens for scripts.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    create = actions.add_parser("create", help="create an account (password asked at a prompt)")
    create.add_argument("email", metavar="EMAIL")
    create.add_argument("--role", choices=ROLES, default="researcher",
                        help="admin or researcher (default researcher)")
    create.add_argument("--password-stdin", action="store_true",
                        help="read the password from the first line of standard input")

    token = actions.add_parser("token", help="print a new API token for an account")
    token.add_argument("email", metavar="EMAIL")
    token.add_argument("--name", default="cli", help="a label for the token (default cli)")
    parser.set_defaults(func=run)


def _read_password(from_stdin: bool) -> str:
    if from_stdin:
        line = sys.stdin.readline()
        return line[:-1] if line.endswith("\n") else line
    if not sys.stdin.isatty():
        raise ValueError("no terminal to ask for the password; pass --password-stdin and pipe it")
    first = getpass.getpass("Password: ")
    if getpass.getpass("Repeat the password: ") != first:
        raise ValueError("the two passwords differ")
    return first


def run(args: argparse.Namespace) -> int:
    url = get_settings().database_url
    if args.action == "create":
        password = _read_password(args.password_stdin)
        migrate(url)
        with _unit_of_work(url) as session:
            user = create_user(session, args.email, password, role=args.role)
            email, role = user.email, user.role
        print(f"created {role} account {email}")
        return 0
    migrate(url)
    with _unit_of_work(url) as session:
        issued = issue_token(session, args.email, name=args.name)
    print(f"API token for {issued.email} (shown once; keep it secret):", file=sys.stderr)
    print(issued.token)
    return 0


@contextmanager
def _unit_of_work(url: str) -> Iterator[Session]:
    engine = make_engine(url)
    try:
        with session_scope(make_sessionmaker(engine)) as session:
            yield session
    finally:
        engine.dispose()
