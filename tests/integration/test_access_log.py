"""The access log of `demeanor serve` holds no session token and no platform worker id.

A real server (its own process, access log on) is sent requests carrying a session token in the
path and MTurk/Prolific ids in the entry page's query; its log file must still record each
request (method, route, status), with those values replaced.
"""

from __future__ import annotations

import logging
from pathlib import Path

import httpx
import pytest

from service.simulation.local_server import LocalServer
from service.web.access_log import REDACTED, RedactParticipantSecrets, redact_path


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        ("/api/v1/sessions/AbC-123_x/trials/7/response",
         f"/api/v1/sessions/{REDACTED}/trials/7/response"),
        ("/api/v1/sessions/AbC-123_x", f"/api/v1/sessions/{REDACTED}"),
        ("/api/v1/sessions/tok/stimuli.json?x=1", f"/api/v1/sessions/{REDACTED}/stimuli.json?x=1"),
        ("/s/demo?workerId=A1B2&assignmentId=X&hitId=H&turkSubmitTo=https%3A%2F%2Fw",
         f"/s/demo?workerId={REDACTED}&assignmentId={REDACTED}&hitId={REDACTED}"
         "&turkSubmitTo=https%3A%2F%2Fw"),
        ("/s/demo?PROLIFIC_PID=P&STUDY_ID=S&SESSION_ID=Q",
         f"/s/demo?PROLIFIC_PID={REDACTED}&STUDY_ID={REDACTED}&SESSION_ID={REDACTED}"),
        ("/api/v1/studies/demo/sessions", "/api/v1/studies/demo/sessions"),  # no token there
        ("/healthz?notworkerId=1", "/healthz?notworkerId=1"),
    ],
)
def test_tokens_and_worker_ids_are_replaced_and_nothing_else(path: str, expected: str) -> None:
    assert redact_path(path) == expected


def test_the_filter_rewrites_only_uvicorn_access_records() -> None:
    access = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1,
                               '%s - "%s %s HTTP/%s" %d',
                               ("127.0.0.1:5", "GET", "/api/v1/sessions/SECRET", "1.1", 200), None)
    other = logging.LogRecord("x", logging.INFO, __file__, 1, "%s", ("/api/v1/sessions/S",), None)
    f = RedactParticipantSecrets()
    assert f.filter(access) and f.filter(other)
    assert "SECRET" not in access.getMessage() and "/api/v1/sessions/" in access.getMessage()
    assert other.getMessage() == "/api/v1/sessions/S"  # not an access record: left alone


def test_a_real_servers_access_log_holds_no_token_and_no_worker_id(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'log.db'}"
    env = {"DEMEANOR_EMBEDDED_WORKER": "false"}
    with LocalServer(url, tmp_path / "server", extra_env=env, access_log=True) as server, \
            httpx.Client(base_url=server.url, timeout=30) as client:
        session = client.post("/api/v1/studies/demo/sessions", json={
            "platform": "prolific", "worker_id": "PID-LOGCHECK-77",
            "prolific_session_id": "SES-LOGCHECK-77"}).json()
        token = session["token"]
        trial = session["trials"][0]
        assert client.get(f"/api/v1/sessions/{token}").status_code == 200
        assert client.get(f"/api/v1/sessions/{token}/stimuli.json").status_code == 200
        ratings = {str(item["name"]): 3 for item in trial["items"]}
        assert client.post(f"/api/v1/sessions/{token}/trials/{trial['id']}/response",
                           json={"ratings": ratings, "watched_ms": 10}).status_code == 201
        assert client.get("/s/demo", params={
            "workerId": "WORKER-LOGCHECK-42", "assignmentId": "ASSIGN-LOGCHECK-42",
            "hitId": "HIT-LOGCHECK-42"}).status_code == 200
    log = server.log_path.read_text()
    for secret in (token, "WORKER-LOGCHECK-42", "ASSIGN-LOGCHECK-42", "HIT-LOGCHECK-42"):
        assert secret not in log
    assert f'"GET /api/v1/sessions/{REDACTED}/stimuli.json HTTP/1.1" 200' in log
    assert f'"POST /api/v1/sessions/{REDACTED}/trials/{trial["id"]}/response HTTP/1.1" 201' in log
    assert f"/s/demo?workerId={REDACTED}&assignmentId={REDACTED}&hitId={REDACTED}" in log
