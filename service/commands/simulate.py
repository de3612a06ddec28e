"""``demeanor simulate``: a simulated crowd takes a study through the HTTP participant API.

``demeanor simulate --url URL --study SLUG --participants N [--concurrency C] [--seed S]``.
The answer model is documented in ``service.simulation.answer_model`` (and the README). Prints a
summary and, last, the same figures as one JSON line; exits 1 when any request failed
unexpectedly or a started session did not complete.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from service.simulation import http_client
from service.simulation.answer_model import CrowdModel
from service.simulation.crowd import CrowdConfig, CrowdReport, check_loopback_url, run_crowd

__all__ = ["check_study", "format_summary", "register", "run"]


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="a simulated crowd that takes a study through the HTTP API (loopback only)",
        description=(
            "Drive a running server's participant API with N simulated participants, "
            "concurrently. Each gait's latent dominance comes from its own features; each "
            "participant adds a bias and each answer noise (see service.simulation.answer_model)."
        ),
    )
    parser.add_argument("--url", required=True, action="append", metavar="URL",
                        help="server base URL, e.g. http://127.0.0.1:8000 (loopback only; "
                        "repeat to spread participants over several servers)")
    parser.add_argument("--study", required=True, metavar="SLUG")
    parser.add_argument("--participants", required=True, type=int, metavar="N")
    parser.add_argument("--concurrency", type=int, default=8, metavar="C",
                        help="participants in flight at once (default 8)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="seed of the answers (default 0)")
    parser.add_argument("--platform", choices=("prolific", "mturk", "direct"), default="prolific")
    parser.add_argument("--sd-bias", type=float, default=CrowdModel.sd_bias,
                        help="participant bias sd (default %(default)s)")
    parser.add_argument("--sd-noise", type=float, default=CrowdModel.sd_noise,
                        help="answer noise sd (default %(default)s)")
    parser.add_argument("--attention-p", type=float, default=CrowdModel.attention_p,
                        help="chance of passing an attention check (default %(default)s)")
    parser.add_argument("--max-seconds", type=float, default=None, metavar="S",
                        help="start no new participant (and retry nothing) after S seconds")
    parser.set_defaults(func=run)


def format_summary(report: CrowdReport) -> str:
    s = report.summary()
    lines = [
        f"sessions: {s['sessions_started']} started, {s['sessions_completed']} completed "
        f"of {s['participants']}",
        f"answers: {s['answers_sent']} sent, {s['answers_acknowledged']} acknowledged "
        f"({s['attention_checks']} attention checks)",
        "failures: " + (", ".join(f"{k} x{v}" for k, v in s["failures"].items()) or "none"),
        f"time: {s['seconds']:.2f} s, {s['sessions_per_s']} sessions/s, "
        f"{s['answers_per_s']} answers/s",
    ]
    for kind, figures in s["latency_ms"].items():
        if figures["n"]:
            lines.append(f"  {kind:<9} n={figures['n']:<6} p50 {figures['p50']:.1f} ms  "
                         f"p99 {figures['p99']:.1f} ms")
    return "\n".join(lines)


def check_study(urls: list[str], slug: str, *, timeout_s: float = 10.0) -> None:
    """Ask each server for the study before any participant starts (``GET
    /api/v1/studies/{slug}``): a ``ValueError`` in one line (exit 2) when a server cannot be
    reached, does not show the study (unknown or draft: the server's own message) or shows it
    but takes no participants (paused, closed)."""
    from urllib.parse import quote

    import httpx

    for url in urls:
        base = check_loopback_url(url)
        try:
            response = httpx.get(f"{base}/api/v1/studies/{quote(slug, safe='')}", timeout=timeout_s)
        except httpx.HTTPError as exc:
            raise ValueError(f"cannot reach {base}: {exc or type(exc).__name__}") from exc
        try:
            body = response.json()
        except ValueError:
            body = None
        if response.status_code != 200:
            detail = body.get("detail") if isinstance(body, dict) else None
            if not isinstance(detail, str):
                detail = f"{base} answered HTTP {response.status_code}"
            raise ValueError(f"study {slug!r}: {detail}")
        status = body.get("status") if isinstance(body, dict) else None
        if status != "open":
            raise ValueError(
                f"study {slug!r} is {status} at {base}; it takes new participants only while open"
            )


def run(args: argparse.Namespace) -> int:
    # A missing or closed study would only show as one failure per participant.
    check_study(list(args.url), args.study)
    model = CrowdModel(sd_bias=args.sd_bias, sd_noise=args.sd_noise, attention_p=args.attention_p)
    config = CrowdConfig(
        urls=tuple(args.url),
        study=args.study,
        participants=args.participants,
        concurrency=args.concurrency,
        seed=args.seed,
        model=model,
        platform=args.platform,
        max_seconds=args.max_seconds,
    )
    report = http_client.run(run_crowd(config))
    print(format_summary(report))
    print(json.dumps(report.summary()))
    ok = report.failed == 0 and report.sessions_completed == report.participants
    return 0 if ok else 1
