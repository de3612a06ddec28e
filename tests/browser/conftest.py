"""A real server and a real browser for the participant journey.

* ``live_server`` (module scope): ``demeanor serve --host 127.0.0.1 --port P`` in a subprocess,
  working directory a temp dir, ``DEMEANOR_DATABASE_URL`` a temp SQLite file; ready once
  ``/healthz`` answers; stopped by its PID at the end.
* ``browser`` (module scope): Debian's Chromium (``/usr/bin/chromium``) through Playwright's sync
  API. Never ``playwright install``. Without Chromium the tests skip with the reason, except under
  ``CI=true`` where they fail.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path(os.environ.get("DEMEANOR_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
IN_CI = os.environ.get("CI", "").lower() == "true"
SERVER_START_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class LiveServer:
    base_url: str
    database_path: Path
    workdir: Path
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _demeanor_command() -> list[str]:
    script = Path(sys.executable).parent / "demeanor"
    return [str(script)] if script.exists() else [sys.executable, "-m", "service"]


def _wait_healthy(url: str, process: subprocess.Popen[bytes], log_path: Path) -> None:
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(
                f"demeanor serve exited with {process.returncode} before /healthz answered:\n"
                + log_path.read_text(errors="replace")[-4000:]
            )
        try:
            with urllib.request.urlopen(url + "/healthz", timeout=2) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.25)
    pytest.fail(
        f"/healthz did not answer within {SERVER_START_TIMEOUT_S:.0f} s:\n"
        + log_path.read_text(errors="replace")[-4000:]
    )


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is not None:
        return
    os.kill(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=15)
    except subprocess.TimeoutExpired:
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=5)


@pytest.fixture(scope="module")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    workdir = tmp_path_factory.mktemp("live")
    database_path = workdir / "demeanor.db"
    port = _free_port()
    env = {
        **os.environ,
        "DEMEANOR_DATABASE_URL": f"sqlite:///{database_path}",
        "DEMEANOR_DATA_DIR": str(workdir),
        # The participant journey needs no queue consumer; keep the server to its one job.
        "DEMEANOR_EMBEDDED_WORKER": "false",
    }
    log_path = workdir / "server.log"
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [*_demeanor_command(), "serve", "--host", "127.0.0.1", "--port", str(port)],
            cwd=workdir,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    base_url = f"http://127.0.0.1:{port}"
    try:
        _wait_healthy(base_url, process, log_path)
        yield LiveServer(base_url, database_path, workdir, log_path)
    finally:
        _stop(process)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        reason = f"Chromium not found at {CHROMIUM} (apt-get install chromium)"
        if IN_CI:
            pytest.fail(reason)
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        instance = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield instance
        finally:
            instance.close()


PAGE_CLOCK_START = datetime(2026, 12, 12, 12, 0, 0, tzinfo=UTC)


def install_paused_clock(page: Any) -> None:
    """Give ``page`` a fake clock that moves only when the test says (``page.clock.run_for``).

    Timers, ``requestAnimationFrame`` and ``performance.now`` follow it, so the player's
    elapsed-time pacing and the retry backoff run exactly as written, however loaded the
    machine is. It survives reloads.
    """
    page.clock.install(time=PAGE_CLOCK_START)
    page.clock.pause_at(PAGE_CLOCK_START + timedelta(seconds=1))
