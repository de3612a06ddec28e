"""A simulated crowd that takes a study through the real HTTP participant API.

Each simulated participant does what the built-in study page does (INTERFACES.md, participant
API): ``POST /api/v1/studies/{slug}/sessions``, then ``GET``s the session's clips in one
bundle (``/api/v1/sessions/{token}/stimuli.json``), for every trial watches its clip and
``POST``s its answer to ``/api/v1/sessions/{token}/trials/{trial_id}/response``, and finally
``POST``s
``/api/v1/sessions/{token}/complete``. How it answers is ``service.simulation.answer_model``.
At most ``concurrency`` participants are in flight at once (a closed loop, no think time), each
over a keep-alive connection of its own, as each browser opens its own (``_participant_client``):
``service.simulation.http_client`` for http://
(the crowd shares the cores with the servers it measures, and httpx spends ~1 ms of CPU a
request against its tens of microseconds), ``httpx.AsyncClient`` for https://. Only loopback
servers are accepted: this is a test and benchmark tool, never a way to send traffic elsewhere.

An answer counts as *acknowledged* when the server answered 201 (stored) or 200 (the identical
answer was already stored, after a retry). Transport errors and 502/503/504 are retried a few
times, as the study page retries until the server confirms; anything else unexpected is a failure,
counted by request kind and status.
"""

from __future__ import annotations

import asyncio
import functools
import gc
import gzip
import hashlib
import ipaddress
import re
import secrets
import ssl
import threading
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urljoin, urlsplit

import httpx
import numpy as np
import orjson

from service.core.gait import Gait
from service.core.gait.features import compute_features
from service.simulation.answer_model import (
    CrowdModel,
    FeatureScale,
    attention_answers,
    latent_dominance,
    likert_answers,
    participant_bias,
    reference_scale,
    watched_ms,
)
from service.simulation.http_client import HttpClient, Response, TransportError

__all__ = [
    "REQUEST_KINDS",
    "CrowdConfig",
    "CrowdReport",
    "check_loopback_url",
    "expected_from_instruction",
    "run_crowd",
]

REQUEST_KINDS = ("session", "stimulus", "answer", "complete")
RETRY_STATUSES = frozenset({502, 503, 504})
MAX_ATTEMPTS = 4
# Features of a clip are computed once per content (keyed by a hash of its joints and its fps),
# for every crowd of the process: a clip's features never change.
_FEATURE_CACHE_MAX = 4096
_feature_cache: dict[tuple[str, float, FeatureScale], tuple[float, int, float]] = {}
_feature_lock = threading.Lock()
_GZIP_MAGIC = b"\x1f\x8b"
# One TLS context for every https client: building one per client costs ~10 ms.
_SSL_CONTEXT: ssl.SSLContext | None = None
# A worker's client: the lean one for http://, httpx for https://. Both answer request(method,
# url, content=, headers=) with a response's status_code, headers.get() and content.
_Client = HttpClient | httpx.AsyncClient
_Response = Response | httpx.Response
_TRANSPORT_ERRORS = (TransportError, httpx.TransportError)


def check_loopback_url(url: str) -> str:
    """``url`` without a trailing slash if its host is loopback; ``ValueError`` otherwise."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"--url {url!r} is not an http(s) URL with a host, e.g. http://127.0.0.1:8000")
    host = parts.hostname
    loopback = host == "localhost"
    if not loopback:
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
    if not loopback:
        raise ValueError(
            f"--url host {host!r} is not a loopback address; the simulator only drives local "
            "servers (127.0.0.0/8, ::1 or localhost)"
        )
    return url.rstrip("/")


_QUOTED = re.compile(r"['\"‘“]([^'\"’”]+)['\"’”]")


def expected_from_instruction(
    instruction: str, items: Sequence[Mapping[str, Any]]
) -> dict[str, int] | None:
    """Read an attention check as a person would: the quoted scale label it asks for.

    "choose 'Agree' for every item" with the default anchors gives 4 for every item. None when
    no quoted text is one of the items' anchors (or a number on their scale).
    """
    quoted = [q.strip().lower() for q in _QUOTED.findall(instruction)]
    if not quoted:
        return None
    expected: dict[str, int] = {}
    for item in items:
        name, lo, hi = str(item["name"]), int(item.get("lo", 1)), int(item.get("hi", 5))
        anchors = [str(a).strip().lower() for a in item.get("anchors") or ()]
        for q in quoted:
            if q in anchors:
                expected[name] = lo + anchors.index(q)
                break
            if q.isdigit() and lo <= int(q) <= hi:
                expected[name] = int(q)
                break
        else:
            return None
    return expected


@dataclass(frozen=True)
class CrowdConfig:
    """One simulated crowd. ``urls`` are servers of one study; participants alternate among them."""

    urls: tuple[str, ...]
    study: str
    participants: int
    concurrency: int = 8
    seed: int = 0
    model: CrowdModel = field(default_factory=CrowdModel)
    platform: str = "prolific"
    timeout_s: float = 60.0
    # "participant": every participant downloads the clips it is shown, as each browser does;
    # "once": one download per clip for the whole crowd (a shared cache).
    stimulus_fetch: str = "participant"
    run_id: str = field(default_factory=lambda: secrets.token_hex(4))
    # After this many seconds no new participant starts and failed requests are not retried;
    # those in flight finish (each request is still bounded by timeout_s).
    max_seconds: float | None = None
    # What an earlier crowd learned of these servers' clips (its ``CrowdReport.clips``): clip
    # URL -> (latent dominance, frames, fps). Their bundles are still downloaded by every
    # participant, but not decoded again: a benchmark's crowd shares the cores with the servers
    # it measures, and decoding a bundle cost it more CPU than a participant's requests.
    known_clips: Mapping[str, tuple[float, int, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.urls:
            raise ValueError("at least one server URL is required")
        object.__setattr__(self, "urls", tuple(check_loopback_url(u) for u in self.urls))
        if self.participants < 1:
            raise ValueError(f"--participants is {self.participants}; expected at least 1")
        if not 1 <= self.concurrency <= 1024:
            raise ValueError(f"--concurrency is {self.concurrency}; expected 1..1024")
        if self.stimulus_fetch not in ("participant", "once"):
            raise ValueError(
                f"stimulus_fetch is {self.stimulus_fetch!r}; allowed: 'participant', 'once'"
            )


@dataclass
class CrowdReport:
    """What happened, for the summary and the benchmark."""

    participants: int = 0
    sessions_started: int = 0
    sessions_completed: int = 0
    answers_sent: int = 0
    answers_acknowledged: int = 0
    attention_checks: int = 0
    seconds: float = 0.0
    failures: Counter[str] = field(default_factory=Counter)
    latencies: dict[str, list[float]] = field(
        default_factory=lambda: {kind: [] for kind in REQUEST_KINDS}
    )
    completion_codes: Counter[str] = field(default_factory=Counter)
    # (worker_id, trial_id) -> ratings acknowledged by the server, for exactly-once checks.
    acknowledged: dict[tuple[str, int], dict[str, int]] = field(default_factory=dict)
    # stimulus URL -> the latent dominance the crowd gave that clip.
    dominance: dict[str, float] = field(default_factory=dict)
    # stimulus URL -> (latent dominance, frames, fps): what CrowdConfig.known_clips takes.
    clips: dict[str, tuple[float, int, float]] = field(default_factory=dict)
    run_id: str = ""
    stopped_early: bool = False

    @property
    def failed(self) -> int:
        return sum(self.failures.values())

    def percentile_ms(self, kind: str, q: float) -> float | None:
        values = self.latencies.get(kind) or []
        return float(np.percentile(np.array(values) * 1000.0, q)) if values else None

    def summary(self) -> dict[str, Any]:
        seconds = self.seconds or float("nan")
        return {
            "participants": self.participants,
            "sessions_started": self.sessions_started,
            "sessions_completed": self.sessions_completed,
            "answers_sent": self.answers_sent,
            "answers_acknowledged": self.answers_acknowledged,
            "attention_checks": self.attention_checks,
            "failures": dict(sorted(self.failures.items())),
            "seconds": round(self.seconds, 3),
            "stopped_early": self.stopped_early,
            "sessions_per_s": round(self.sessions_completed / seconds, 2),
            "answers_per_s": round(self.answers_acknowledged / seconds, 2),
            "latency_ms": {
                kind: {
                    "n": len(self.latencies[kind]),
                    "p50": _round(self.percentile_ms(kind, 50)),
                    "p99": _round(self.percentile_ms(kind, 99)),
                }
                for kind in REQUEST_KINDS
            },
        }


def _round(value: float | None) -> float | None:
    return None if value is None else round(value, 2)


class _UnexpectedStatus(Exception):
    def __init__(self, kind: str, status: int | str) -> None:
        super().__init__(f"{kind}: {status}")
        self.key = f"{kind}:{status}"


class _Crowd:
    def __init__(self, config: CrowdConfig, scale: FeatureScale) -> None:
        self.config = config
        self.scale = scale
        self.report = CrowdReport(participants=config.participants)
        # Clip URL -> (latent dominance, frames, fps), as CrowdReport.clips.
        self.clip_facts: dict[str, tuple[float, int, float]] = dict(config.known_clips)
        # Past it no new participant starts and no failed request is retried.
        self.deadline: float | None = None

    def _past_deadline(self) -> bool:
        return self.deadline is not None and time.perf_counter() > self.deadline

    async def request(
        self, client: _Client, kind: str, method: str, url: str, *,
        json: Any = None, expect: tuple[int, ...], headers: dict[str, str] | None = None,
    ) -> _Response:
        body = None if json is None else orjson.dumps(json)
        if body is not None:
            headers = {**(headers or {}), "content-type": "application/json"}
        for attempt in range(MAX_ATTEMPTS):
            started = time.perf_counter()
            try:
                response = await client.request(method, url, content=body, headers=headers)
            except _TRANSPORT_ERRORS as exc:
                if attempt + 1 == MAX_ATTEMPTS or self._past_deadline():
                    raise _UnexpectedStatus(kind, type(exc).__name__) from exc
                await asyncio.sleep(0.1 * 2**attempt)
                continue
            self.report.latencies[kind].append(time.perf_counter() - started)
            if response.status_code in expect:
                return response
            retry = attempt + 1 < MAX_ATTEMPTS and not self._past_deadline()
            if response.status_code in RETRY_STATUSES and retry:
                await asyncio.sleep(0.1 * 2**attempt)
                continue
            raise _UnexpectedStatus(kind, response.status_code)
        raise _UnexpectedStatus(kind, "exhausted")  # not reached: the loop returns or raises

    async def clips(
        self, client: _Client, base: str, token: str, trials: list[dict[str, Any]]
    ) -> None:
        """Know every clip of the session: its latent dominance, frames and fps.

        Every participant downloads its session's bundle (``stimulus_fetch="participant"``)
        right after sign-up, as the study page does; with ``"once"`` only while a clip is new.
        gzip, as a browser asks: the server sends its cached gzip pieces, and they are unpacked
        only when a clip is new (each clip's features are computed once per content).
        """
        urls = [_clip_url(base, t) for t in trials]
        if self.config.stimulus_fetch == "once" and all(u in self.clip_facts for u in urls):
            return
        response = await self.request(
            client, "stimulus", "GET", f"{base}/api/v1/sessions/{token}/stimuli.json",
            expect=(200,), headers={"accept-encoding": "gzip"},
        )
        if all(u in self.clip_facts for u in urls):
            return
        content = response.content
        if content[:2] == _GZIP_MAGIC:  # the lean client leaves the body as sent; httpx unpacks
            content = gzip.decompress(content)
        by_id = {int(clip["id"]): clip for clip in orjson.loads(content)["stimuli"]}
        for trial in trials:
            url = _clip_url(base, trial)
            if url not in self.clip_facts:
                clip = by_id[int(trial["stimulus_id"])]
                self.clip_facts[url] = self._features(clip)

    def _features(self, clip: dict[str, Any]) -> tuple[float, int, float]:
        frames = np.asarray(clip.get("frames", clip.get("joints")), dtype=np.float64)
        fps = float(clip["fps"])
        key = (hashlib.blake2b(frames.tobytes(), digest_size=16).hexdigest(), fps, self.scale)
        with _feature_lock:
            found = _feature_cache.get(key)
        if found is not None:
            return found
        gait = Gait(frames=frames, fps=fps)
        value = (latent_dominance(compute_features(gait), self.scale), gait.frames.shape[0],
                 gait.fps)
        with _feature_lock:
            if len(_feature_cache) >= _FEATURE_CACHE_MAX:
                _feature_cache.clear()
            _feature_cache[key] = value
        return value

    async def participant(self, client: _Client, index: int) -> None:
        config = self.config
        rng = np.random.default_rng([config.seed, index])
        base = config.urls[index % len(config.urls)]
        worker = f"sim-{config.run_id}-{index}"
        sign_up: dict[str, Any] = {"platform": config.platform, "worker_id": worker}
        if config.platform == "prolific":
            sign_up |= {"prolific_study_id": f"sim-{config.run_id}",
                        "prolific_session_id": f"{worker}-s"}
        elif config.platform == "mturk":
            sign_up |= {"assignment_id": f"{worker}-a", "hit_id": f"sim-{config.run_id}"}
        response = await self.request(
            client, "session", "POST", f"{base}/api/v1/studies/{config.study}/sessions",
            # 200 is the same worker resumed: what a retried sign-up gets if the first attempt
            # was stored but its answer was lost on the way back.
            json=sign_up, expect=(200, 201),
        )
        self.report.sessions_started += 1
        session = orjson.loads(response.content)
        token = session["token"]
        bias = participant_bias(rng, config.model)
        pending = [t for t in session["trials"] if not t.get("answered")]  # a resume: stored
        if pending:
            await self.clips(client, base, token, pending)
        for trial in pending:
            items = trial.get("items") or []
            names = [str(item["name"]) for item in items]
            url = _clip_url(base, trial)
            d, n_frames, fps = self.clip_facts[url]
            instruction = trial.get("instruction")
            expected = expected_from_instruction(instruction, items) if instruction else None
            if expected is not None:
                self.report.attention_checks += 1
                ratings = attention_answers(expected, rng, config.model)
            else:
                ratings = likert_answers(d, bias, names, rng, config.model)
            answer = {"ratings": ratings, "watched_ms": watched_ms(n_frames, fps, rng)}
            self.report.answers_sent += 1
            await self.request(
                client, "answer", "POST",
                f"{base}/api/v1/sessions/{token}/trials/{trial['id']}/response",
                json=answer, expect=(200, 201),
            )
            self.report.answers_acknowledged += 1
            self.report.acknowledged[(worker, int(trial["id"]))] = ratings
        done = await self.request(
            client, "complete", "POST", f"{base}/api/v1/sessions/{token}/complete",
            json={}, expect=(200,),
        )
        self.report.sessions_completed += 1
        self.report.completion_codes[str(orjson.loads(done.content).get("completion_code"))] += 1

    async def run(self) -> CrowdReport:
        config = self.config
        queue: asyncio.Queue[int] = asyncio.Queue()
        for index in range(config.participants):
            queue.put_nowait(index)

        started = time.perf_counter()
        deadline = None if config.max_seconds is None else started + config.max_seconds
        self.deadline = deadline

        async def worker() -> None:
            while True:
                if deadline is not None and time.perf_counter() > deadline:
                    self.report.stopped_early = not queue.empty()
                    return
                try:
                    index = queue.get_nowait()
                except asyncio.QueueEmpty:
                    return
                try:
                    async with _participant_client(config) as client:
                        await self.participant(client, index)
                except _UnexpectedStatus as exc:
                    self.report.failures[exc.key] += 1
                except (KeyError, TypeError, ValueError, orjson.JSONDecodeError) as exc:
                    self.report.failures[f"malformed:{type(exc).__name__}"] += 1

        await asyncio.gather(
            *(worker() for _ in range(min(config.concurrency, config.participants)))
        )
        self.report.seconds = time.perf_counter() - started
        self.report.clips = dict(self.clip_facts)
        self.report.dominance = {url: d for url, (d, _, _) in self.clip_facts.items()}
        self.report.run_id = config.run_id
        return self.report


def _participant_client(config: CrowdConfig) -> _Client:
    """One client per participant (a participant talks to one server): its keep-alive HTTP/1.1
    connection opens with the participant's first request and closes when it is done, as a
    browser of its own would.

    A connection kept for all of a worker's participants instead stays, for the whole run, in
    whichever server process accepted it. A server whose processes share one listening socket
    (gunicorn's, psiTurk's) then serves the crowd from the processes that happened to accept
    at the start: psiTurk's 8 connections all landed in one of its 5 workers, which ran at
    14.2 participants/s while the 4 others idled, against 25.0/s with a connection per
    participant (BENCHMARKS.md). For httpx, a pool per participant rather than one shared:
    httpcore's pool scans every connection on every request (one shared pool of 2 x
    concurrency cost more CPU than the requests).
    """
    if all(url.startswith("http://") for url in config.urls):
        return HttpClient(timeout_s=config.timeout_s)
    per_url = len(config.urls)
    limits = httpx.Limits(max_connections=per_url, max_keepalive_connections=per_url,
                          keepalive_expiry=30.0)
    return httpx.AsyncClient(timeout=config.timeout_s, limits=limits, verify=_ssl_context())


def _clip_url(base: str, trial: dict[str, Any]) -> str:
    """The trial's clip as an absolute URL: what the report's ``dominance`` is keyed by."""
    return _absolute_url(base, str(trial["stimulus_url"]))


@functools.lru_cache(maxsize=8192)
def _absolute_url(base: str, url: str) -> str:
    # Cached: a study has a few hundred clips, and urljoin (about 10 us) three times per trial
    # was a tenth of the crowd's CPU, which the servers it measures share.
    return urljoin(base + "/", url)


def _ssl_context() -> ssl.SSLContext:
    global _SSL_CONTEXT
    if _SSL_CONTEXT is None:
        _SSL_CONTEXT = ssl.create_default_context()
    return _SSL_CONTEXT


async def run_crowd(config: CrowdConfig, *, scale: FeatureScale | None = None) -> CrowdReport:
    """Run the crowd of ``config`` to the end and report; never raises for server errors."""
    crowd = _Crowd(config, scale or reference_scale())
    # Every bundle parsed makes some hundred thousand objects, and each full collection then
    # walked everything the process holds (numpy, numba, the report): measured stalls of the
    # crowd's event loop of up to 1.4 s, counted as the server's latency. What exists now is
    # moved out of the collector's sight for the run; new garbage is still collected.
    gc.collect()
    gc.freeze()
    try:
        return await crowd.run()
    finally:
        gc.unfreeze()
