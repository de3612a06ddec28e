"""Start and stop a local ``demeanor serve`` process, for the crowd's tests and the benchmark.

The server binds to 127.0.0.1 on a free port, gets its database URL and data directory through
the environment (as a user would set them), and is stopped by its own PID (its process group,
which it leads), never by name.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType

import httpx

__all__ = ["LocalServer", "free_port", "process_cpu_seconds", "stop_process_group"]


def process_cpu_seconds(pid: int, *, reaped_children: bool = False) -> float:
    """User + system CPU seconds process ``pid`` has used so far (Linux ``/proc``), with its
    waited-for children's if ``reaped_children``; FileNotFoundError once it is gone."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    # Fields after the parenthesised command name: utime, stime, cutime, cstime are the 12th
    # to the 15th.
    fields = stat.rsplit(")", 1)[1].split()
    ticks = fields[11:15] if reaped_children else fields[11:13]
    return sum(int(value) for value in ticks) / os.sysconf("SC_CLK_TCK")


def stop_process_group(process: subprocess.Popen[bytes] | None, timeout_s: float = 15.0) -> None:
    """Stop a server started with ``start_new_session`` (so it leads its own process group,
    which reaches its workers and nothing else): SIGTERM, then SIGKILL after ``timeout_s``."""
    if process is None or process.poll() is not None:
        return
    os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=timeout_s)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class LocalServer:
    """``demeanor serve --host 127.0.0.1 --port P`` in a subprocess; a context manager."""

    def __init__(
        self,
        database_url: str,
        data_dir: Path,
        *,
        port: int | None = None,
        demo: bool = True,
        extra_env: dict[str, str] | None = None,
        startup_timeout_s: float = 120.0,
        access_log: bool = True,
    ) -> None:
        self.database_url = database_url
        self.data_dir = Path(data_dir)
        self.port = port or free_port()
        self.demo = demo
        self.extra_env = dict(extra_env or {})
        self.startup_timeout_s = startup_timeout_s
        self.access_log = access_log
        self.process: subprocess.Popen[bytes] | None = None
        self.log_path = self.data_dir / f"server-{self.port}.log"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> LocalServer:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        env = {
            **os.environ,
            "DEMEANOR_DATABASE_URL": self.database_url,
            "DEMEANOR_DATA_DIR": str(self.data_dir),
            **self.extra_env,
        }
        command = [sys.executable, "-m", "service", "serve", "--host", "127.0.0.1",
                   "--port", str(self.port)]
        if not self.demo:
            command.append("--no-demo")
        if not self.access_log:
            command.append("--no-access-log")
        with self.log_path.open("wb") as log:
            self.process = subprocess.Popen(
                command, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                cwd=self.data_dir, start_new_session=True,
            )
        self._wait_ready()
        return self

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            if self.process is not None and self.process.poll() is not None:
                raise RuntimeError(
                    f"demeanor serve on port {self.port} exited with {self.process.returncode} "
                    f"before answering /healthz:\n{self.log()}"
                )
            try:
                if httpx.get(f"{self.url}/healthz", timeout=2.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(
            f"demeanor serve on port {self.port} did not answer /healthz within "
            f"{self.startup_timeout_s:.0f} s:\n{self.log()}"
        )

    def cpu_seconds(self) -> float:
        """User + system CPU time the server process has used so far (Linux ``/proc``)."""
        if self.process is None:
            return 0.0
        try:
            return process_cpu_seconds(self.process.pid)
        except FileNotFoundError:
            return 0.0

    def loaded_libraries(self) -> set[str]:
        """Which of uvloop and httptools the server process has loaded (Linux ``/proc``)."""
        if self.process is None:
            return set()
        try:
            maps = Path(f"/proc/{self.process.pid}/maps").read_text()
        except (FileNotFoundError, PermissionError):
            return set()
        return {name for name in ("uvloop", "httptools") if name in maps}

    def log(self) -> str:
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")[-4000:]
        except FileNotFoundError:
            return ""

    def stop(self, timeout_s: float = 15.0) -> None:
        stop_process_group(self.process, timeout_s)

    def kill(self) -> None:
        """SIGKILL the server's process group at once, as a crash would (no graceful shutdown)."""
        process = self.process
        if process is None or process.poll() is not None:
            return
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=15)

    def __enter__(self) -> LocalServer:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
