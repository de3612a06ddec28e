"""Sign-in throttling: the window arithmetic with a fake clock, and the login form's 429."""

from __future__ import annotations

import re
import secrets
from typing import Any

import pytest

from service.accounts import create_user
from service.accounts.throttle import LoginThrottle
from service.db.engine import session_scope

PASSWORD = "correct horse battery staple"


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_window_arithmetic() -> None:
    clock = FakeClock()
    throttle = LoginThrottle(max_failures=3, window_s=60, clock=clock)
    for step in range(3):
        assert throttle.retry_after(["a"]) == 0
        throttle.failed(["a"])
        clock.now += 10 * (step < 2)  # failures at t = 1000, 1010, 1020
    # Blocked until the oldest of the last three failures (t=1000) leaves the window: t=1060.
    assert throttle.retry_after(["a"]) == pytest.approx(40)
    assert throttle.retry_after(["b"]) == 0
    assert throttle.retry_after(["b", "a"]) == pytest.approx(40)
    clock.now = 1060.0
    assert throttle.retry_after(["a"]) == 0  # t=1000 expired: two failures left
    throttle.failed(["a"])
    assert throttle.retry_after(["a"]) == pytest.approx(10)  # now t=1010 is the oldest of three
    throttle.succeeded("a")
    assert throttle.retry_after(["a"]) == 0


def test_memory_stays_bounded() -> None:
    throttle = LoginThrottle(max_failures=2, window_s=60, clock=FakeClock(), max_keys=100)
    for i in range(1000):
        throttle.failed([f"spray-{i}"])
    assert len(throttle._failures) <= 100


def test_invalid_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="max_failures >= 1 and window_s > 0, got 0 and 60"):
        LoginThrottle(max_failures=0, window_s=60)


def _login(client: Any, email: str, password: str) -> Any:
    page = client.get("/admin/login")
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', page.text)
    assert csrf
    return client.post("/admin/login", follow_redirects=False,
                       data={"email": email, "password": password, "csrf_token": csrf.group(1)})


def test_login_form_answers_429_after_too_many_failures(client: Any) -> None:
    clock = FakeClock()
    client.app.state.login_throttle = LoginThrottle(max_failures=3, window_s=600, clock=clock)
    email = f"throttled-{secrets.token_hex(4)}@example.org"
    with session_scope(client.app.state.sessionmaker) as session:
        create_user(session, email, PASSWORD)
    for _ in range(3):
        assert _login(client, email, "wrong password!").status_code == 401
    blocked = _login(client, email, PASSWORD)  # even the right password waits
    assert blocked.status_code == 429
    assert blocked.headers["retry-after"] == "600"
    assert "Too many failed sign-ins" in blocked.text
    clock.now += 601
    assert _login(client, email, PASSWORD).status_code == 303
