"""``demeanor serve [--host H] [--port P] [--workers N] [--no-demo]``.

Migrates the database to the newest schema, seeds the ``demo`` study when the database has no
study yet, prints the participant link (only when the ``demo`` study is open; otherwise a line
saying why there is none and how to open it), the dashboard and the API docs URLs, then runs uvicorn
with the ``create_app`` factory (``--workers N`` starts N processes; use PostgreSQL for more than
one, or keep SQLite, which serialises writers across processes too).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sqlalchemy.engine import make_url

from service.config import Settings, get_settings
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.migrate import migrate, startup_lock
from service.db.repositories.study import get_study
from service.demo import DEMO_SLUG, seed_demo

__all__ = [
    "KEEP_ALIVE_S",
    "demo_exists",
    "demo_status",
    "participant_link_line",
    "prepare_database",
    "register",
    "run",
    "startup_lines",
    "urls",
]

_OPEN_HINT = (
    "open it with `demeanor import PATH... --dataset NAME --study {slug} --open` "
    "(participants can join only an open study)"
)


def prepare_database(settings: Settings, *, demo: bool = True) -> bool:
    """Migrate, and seed the demo study on an empty database; True when it was seeded.

    Replicas starting together take turns (``startup_lock``), so exactly one of them migrates
    and at most one seeds.
    """
    with startup_lock(settings.database_url):
        migrate(settings.database_url)
        if not demo:
            return False
        engine = make_engine(settings.database_url)
        try:
            with session_scope(make_sessionmaker(engine)) as session:
                return seed_demo(session) is not None
        finally:
            engine.dispose()


def demo_status(settings: Settings) -> str | None:
    """The ``demo`` study's status ("open", "draft", ...), or None when there is none."""
    engine = make_engine(settings.database_url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            study = get_study(session, DEMO_SLUG)
            return None if study is None else str(study.status)
    finally:
        engine.dispose()


def demo_exists(settings: Settings) -> bool:
    return demo_status(settings) is not None


def participant_link_line(status: str | None, link: str) -> str:
    """The link for an open demo study; otherwise why there is no link and what to do."""
    if status == "open":
        return f"participant link:  {link}"
    hint = _OPEN_HINT.format(slug=DEMO_SLUG)
    if status is None:
        return (
            f"participant link:  none: there is no study {DEMO_SLUG!r} (serve seeds it only "
            f"into an empty database, unless --no-demo); create and {hint}"
        )
    return f"participant link:  none: study {DEMO_SLUG!r} is {status}; {hint}"


def startup_lines(settings: Settings, host: str, port: int) -> list[str]:
    """What ``serve`` prints before it starts: database, participant link, dashboard, docs."""
    where = urls(settings, host, port)
    # Never print a password that the URL may carry.
    shown_url = make_url(settings.database_url).render_as_string(hide_password=True)
    return [
        f"database:          {shown_url}",
        participant_link_line(demo_status(settings), where["study"]),
        f"dashboard:         {where['dashboard']}",
        f"API docs:          {where['docs']}",
    ]


def urls(settings: Settings, host: str, port: int) -> dict[str, str]:
    """Where to go: the demo study's link, the dashboard and the API docs."""
    if settings.public_base_url:
        base = settings.public_base_url.rstrip("/")
    else:
        shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
        shown = f"[{shown}]" if ":" in shown else shown
        base = f"http://{shown}:{port}"
    return {
        "study": f"{base}/s/{DEMO_SLUG}",
        "dashboard": f"{base}/admin",
        "docs": f"{base}/docs",
    }


# Keep-alive outlasts a participant's wait between requests under load (uvicorn's default is
# 5 s, the same as common clients' idle expiry): a connection the server closes just as the
# client reuses it is a failed request.
KEEP_ALIVE_S = 30


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="migrate, seed the demo study, and serve the web application",
        description="Run the study service (participant pages, API, dashboard).",
    )
    parser.add_argument("--host", default="127.0.0.1", help="interface (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    parser.add_argument("--workers", type=int, default=1, metavar="N",
                        help="uvicorn worker processes (default 1)")
    parser.add_argument("--no-demo", action="store_true",
                        help="do not create the demo study on an empty database")
    parser.add_argument("--forwarded-allow-ips", default="127.0.0.1", metavar="IPS",
                        help="proxies trusted for X-Forwarded-* headers (default 127.0.0.1)")
    parser.add_argument("--no-access-log", action="store_true",
                        help="do not log every request (benchmarks; errors are still logged)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise ValueError(f"--workers is {args.workers}; expected >= 1")
    if not 0 < args.port < 65536:
        raise ValueError(f"--port is {args.port}; expected 1..65535")
    import uvicorn

    from service.web.access_log import log_config as access_log_config
    from service.web.http_protocol import CoalescingHttpToolsProtocol

    settings = get_settings()
    seeded = prepare_database(settings, demo=not args.no_demo)
    if seeded:
        print(f"created the demo study {DEMO_SLUG!r} (179 synthetic gaits in 3 datasets)")
    for line in startup_lines(settings, args.host, args.port):
        print(line)
    sys.stdout.flush()
    uvicorn.run(
        "service.web.app:create_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        proxy_headers=True,
        forwarded_allow_ips=args.forwarded_allow_ips,
        log_level="info",
        access_log=not getattr(args, "no_access_log", False),
        # Session tokens and platform worker ids never reach the access log (service.web).
        log_config=access_log_config(),
        timeout_keep_alive=KEEP_ALIVE_S,
        # httptools, with a response's head and body sent in one write (service.web).
        http=CoalescingHttpToolsProtocol,
    )
    return 0
