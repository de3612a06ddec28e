"""``demeanor simulate`` against a real ``demeanor serve`` subprocess with the demo study.

One server (SQLite file, a free port on 127.0.0.1) for the module; afterwards the database and
the HTTP export must hold every acknowledged answer exactly once.
"""

from __future__ import annotations

import asyncio
import csv
import io
import json
import re
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from sqlalchemy import select

from service.accounts import create_user, issue_token
from service.cli import main
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.study import Answer, Participant, ParticipantStatus, Trial
from service.simulation.crowd import CrowdConfig, CrowdReport, run_crowd
from service.simulation.http_client import HttpClient
from service.simulation.local_server import LocalServer

# Starting a real server and seeding the 179-gait demo study takes several seconds.
pytestmark = pytest.mark.slow
# uvicorn's access line: '127.0.0.1:PORT - "METHOD PATH HTTP/1.1" STATUS'.
_ACCESS_LINE = re.compile(r'127\.0\.0\.1:(\d+) - "[A-Z]+ (\S+) HTTP/1\.1"')


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    folder = tmp_path_factory.mktemp("crowd")
    url = f"sqlite:///{folder / 'crowd.db'}"
    with LocalServer(url, folder, extra_env={"DEMEANOR_EMBEDDED_WORKER": "false"}) as running:
        yield running


@pytest.fixture(scope="module")
def crowd(server: LocalServer) -> CrowdReport:
    config = CrowdConfig(urls=(server.url,), study="demo", participants=8, concurrency=4, seed=3)
    return asyncio.run(run_crowd(config))


def _stored(server: LocalServer, run_id: str) -> list[tuple[str, int, int, dict[str, int], str]]:
    """(worker_id, trial_id, stimulus_id, ratings, status) of this run's stored answers."""
    engine = make_engine(server.database_url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            rows = session.execute(
                select(Participant.worker_id, Answer.trial_id, Trial.stimulus_id, Answer.ratings,
                       Participant.status)
                .join(Participant, Participant.id == Answer.participant_id)
                .join(Trial, Trial.id == Answer.trial_id)
                .where(Participant.worker_id.like(f"sim-{run_id}-%"))
            ).all()
            return [(w, t, s, dict(r), st) for w, t, s, r, st in rows]
    finally:
        engine.dispose()


def test_every_participant_completes_without_failures(crowd: CrowdReport) -> None:
    assert crowd.failures == {}
    assert crowd.sessions_started == crowd.sessions_completed == 8
    assert crowd.answers_sent == crowd.answers_acknowledged > 0
    assert crowd.attention_checks == 8  # the demo study has one check per participant
    assert len(crowd.completion_codes) == 1


def test_every_acknowledged_answer_is_stored_exactly_once(
    server: LocalServer, crowd: CrowdReport
) -> None:
    stored = _stored(server, crowd.run_id)
    assert len(stored) == crowd.answers_acknowledged
    keys = [(worker, trial) for worker, trial, _, _, _ in stored]
    assert len(set(keys)) == len(keys)
    assert {key: ratings for key, (_, _, _, ratings, _) in zip(keys, stored, strict=True)} == (
        crowd.acknowledged
    )
    assert {status for *_, status in stored} == {ParticipantStatus.COMPLETED.value}


def test_answers_follow_the_latent_dominance(server: LocalServer, crowd: CrowdReport) -> None:
    """Rating answers carry the gait's latent dominance: a classifier has something to learn."""
    d, signed = [], []
    for _, _, stimulus_id, ratings, _ in _stored(server, crowd.run_id):
        url = f"{server.url}/api/v1/stimuli/{stimulus_id}.json"
        if ratings == {"submissive": 4, "withdrawn": 4, "dominant": 4, "confident": 4}:
            continue  # most likely the attention check ("choose 'Agree' for every item")
        d.append(crowd.dominance[url])
        signed.append(ratings["dominant"] + ratings["confident"] - ratings["submissive"]
                      - ratings["withdrawn"])
    assert len(d) >= 40
    assert np.corrcoef(d, signed)[0, 1] > 0.7


def test_the_http_export_holds_the_same_answers(server: LocalServer, crowd: CrowdReport) -> None:
    engine = make_engine(server.database_url)
    try:
        with session_scope(make_sessionmaker(engine)) as session:
            create_user(session, "crowd-check@example.org", "a long enough password")
            token = issue_token(session, "crowd-check@example.org").token
    finally:
        engine.dispose()
    response = httpx.get(f"{server.url}/api/v1/studies/demo/export/responses.csv",
                         headers={"Authorization": f"Bearer {token}"}, timeout=30)
    assert response.status_code == 200
    rows = [r for r in csv.DictReader(io.StringIO(response.text))
            if r["worker_id"].startswith(f"sim-{crowd.run_id}-")]
    assert len(rows) == 4 * crowd.answers_acknowledged
    exported = {(r["worker_id"], int(r["trial_id"]), r["item"]): int(r["rating"]) for r in rows}
    expected = {(w, t, item): v for (w, t), ratings in crowd.acknowledged.items()
                for item, v in ratings.items()}
    assert exported == expected


def test_cli_summary_and_exit_code(server: LocalServer, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", "--url", server.url, "--study", "demo", "--participants", "2",
                 "--concurrency", "2", "--seed", "9"])
    out = capsys.readouterr().out
    assert code == 0
    assert "failures: none" in out
    figures = json.loads(out.strip().splitlines()[-1])
    assert figures["sessions_completed"] == 2
    assert figures["answers_acknowledged"] == figures["answers_sent"] > 0


def test_cli_fails_visibly_for_an_unknown_study(
    server: LocalServer, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["simulate", "--url", server.url, "--study", "no-such-study",
                 "--participants", "2"])
    assert code == 2  # QA 11: the study is checked first, no participant runs
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == (
        "demeanor simulate: error: study 'no-such-study': no study with slug 'no-such-study'\n"
    )


def test_a_crowd_told_the_clips_downloads_its_bundles_but_does_not_decode_them(
    server: LocalServer, crowd: CrowdReport
) -> None:
    """``known_clips`` (a benchmark passes what its warm-up learned) is used as given: told a
    dominance no decoding would give, the crowd answers with it; each participant still
    downloads its bundle, and clips it was not told of are decoded as usual."""
    told = {url: (3.0, n_frames, fps) for url, (_, n_frames, fps) in crowd.clips.items()}
    assert told and set(crowd.clips) == set(crowd.dominance)
    config = CrowdConfig(urls=(server.url,), study="demo", participants=6, concurrency=3,
                         seed=4, known_clips=told)
    report = asyncio.run(run_crowd(config))
    assert report.failures == {} and report.sessions_completed == 6
    assert len(report.latencies["stimulus"]) == 6  # one bundle download per participant
    assert all(report.dominance[url] == 3.0 for url in told)
    decoded = set(report.dominance) - set(told)
    assert all(abs(report.dominance[url]) < 3.0 for url in decoded)
    assert set(report.clips) == set(report.dominance)


def test_each_participant_has_a_connection_of_its_own(server: LocalServer) -> None:
    """As each participant's browser would: one connection from sign-up to completion, and no
    two participants on one (a connection kept for a worker's participants stays with the
    server process that accepted it: BENCHMARKS.md). Read from the server's access log, whose
    lines name the client's address and port."""
    logged = server.log_path.stat().st_size
    config = CrowdConfig(urls=(server.url,), study="demo", participants=3, concurrency=1,
                         seed=5)
    report = asyncio.run(run_crowd(config))
    assert report.failures == {} and report.sessions_completed == 3
    time.sleep(0.2)  # the access log's last lines
    with server.log_path.open("rb") as log:
        log.seek(logged)
        lines = log.read().decode("utf-8", errors="replace").splitlines()
    requests = [match.groups() for match in map(_ACCESS_LINE.search, lines) if match]
    ports = [port for port, _ in requests]
    sign_ups = [port for port, path in requests if path == "/api/v1/studies/demo/sessions"]
    completions = [port for port, path in requests if path.endswith("/complete")]
    assert len(sign_ups) == len(set(sign_ups)) == 3  # three connections, one per participant
    assert completions == sign_ups  # each participant completed on the connection it began on
    assert len(requests) == report.answers_sent + 3 * 3  # sign-up, bundle, completion each
    assert ports == sorted(ports, key=sign_ups.index)  # one after the other, each its own


def test_a_time_bound_stops_the_crowd(server: LocalServer) -> None:
    config = CrowdConfig(urls=(server.url,), study="demo", participants=5, max_seconds=0.0)
    report = asyncio.run(run_crowd(config))
    assert report.stopped_early
    assert report.sessions_started == 0
    assert report.summary()["stopped_early"] is True


def test_cli_refuses_a_remote_host(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["simulate", "--url", "http://example.org:8000", "--study", "demo",
                 "--participants", "1"])
    assert code == 2
    assert "not a loopback address" in capsys.readouterr().err


def test_server_is_stopped_by_pid(tmp_path: Path) -> None:
    with LocalServer(f"sqlite:///{tmp_path / 'stop.db'}", tmp_path, demo=False) as running:
        assert httpx.get(f"{running.url}/healthz", timeout=5).status_code == 200
        process: Any = running.process
    assert process.poll() is not None
    with pytest.raises(httpx.TransportError):
        httpx.get(f"{running.url}/healthz", timeout=2)


class _FaultyProxy:
    """A real proxy in front of the server that fails on purpose, as networks and servers do.

    * Every fifth request that arrives on an already used connection is dropped unanswered
      and the connection closed, as a server's keep-alive timer does when it fires as a request
      arrives: the crowd's client must resend it on a new connection, unseen by the crowd.
    * The first sign-up is answered 502 without reaching the server: the crowd retries it.
    * Every answer is forwarded (and stored) but its first response is replaced by a 503: the
      crowd retries, and the server's 200 for the identical answer acknowledges it.
    """

    def __init__(self, upstream: str) -> None:
        self.upstream = upstream
        self.faults: Counter[str] = Counter()
        self.requests = 0
        self.answered: set[str] = set()

    async def handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        on_this_connection = 0
        try:
            async with HttpClient(timeout_s=30) as upstream:
                while True:
                    try:
                        head = await reader.readuntil(b"\r\n\r\n")
                    except (asyncio.IncompleteReadError, ConnectionError):
                        return
                    method, target, headers = _parse_request_head(head)
                    body = await reader.readexactly(int(headers.get("content-length", "0")))
                    on_this_connection += 1
                    self.requests += 1
                    if on_this_connection > 1 and self.requests % 5 == 0:
                        self.faults["dropped"] += 1
                        return
                    if target.endswith("/sessions") and not self.faults["502"]:
                        self.faults["502"] += 1
                        writer.write(_response_bytes(502, {}, b"bad gateway"))
                        continue
                    forwarded = {k: v for k, v in headers.items()
                                 if k in ("content-type", "accept-encoding")}
                    response = await upstream.request(method, self.upstream + target,
                                                      headers=forwarded,
                                                      content=body if method == "POST" else None)
                    if target.endswith("/response") and target not in self.answered:
                        self.answered.add(target)
                        self.faults["503"] += 1
                        writer.write(_response_bytes(503, {}, b"unavailable"))
                        continue
                    kept = {k: v for k in ("content-type", "etag")
                            if (v := response.headers.get(k)) is not None}
                    writer.write(_response_bytes(response.status_code, kept, response.content))
                    await writer.drain()
        finally:
            writer.close()


def _parse_request_head(head: bytes) -> tuple[str, str, dict[str, str]]:
    request_line, *fields = head.decode("latin-1")[:-4].split("\r\n")
    method, target, _version = request_line.split(" ")
    headers = {}
    for field in fields:
        name, _, value = field.partition(":")
        headers[name.strip().lower()] = value.strip()
    return method, target, headers


def _response_bytes(status: int, headers: dict[str, str], body: bytes) -> bytes:
    lines = [f"HTTP/1.1 {status} X", *(f"{k}: {v}" for k, v in headers.items()),
             f"content-length: {len(body)}"]
    return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1") + body


def test_dropped_connections_and_retried_statuses_lose_nothing(server: LocalServer) -> None:
    upstream = server.url

    async def go() -> tuple[CrowdReport, _FaultyProxy]:
        proxy = _FaultyProxy(upstream)
        listening = await asyncio.start_server(proxy.handle, "127.0.0.1", 0)
        port = int(listening.sockets[0].getsockname()[1])
        config = CrowdConfig(urls=(f"http://127.0.0.1:{port}",), study="demo", participants=6,
                             concurrency=3, seed=11, timeout_s=30.0)
        async with listening:
            return await run_crowd(config), proxy

    report, proxy = asyncio.run(go())
    assert report.failures == {}
    assert report.sessions_completed == 6
    assert report.answers_sent == report.answers_acknowledged > 0
    assert proxy.faults["dropped"] > 0 and proxy.faults["502"] == 1
    assert proxy.faults["503"] == report.answers_sent
    # Each attempt that got a response has its latency; a dropped request was resent unseen.
    assert len(report.latencies["session"]) == 6 + 1
    assert len(report.latencies["answer"]) == 2 * report.answers_sent
    # Every answer reached the server twice; it is stored once, as acknowledged.
    stored = _stored(server, report.run_id)
    assert len(stored) == report.answers_acknowledged
    assert {(w, t): r for w, t, _, r, _ in stored} == report.acknowledged
