"""``demeanor users create`` / ``token`` against a real database; the token opens the API."""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.cli import main
from service.config import Settings, get_settings
from service.web.app import create_app


@pytest.fixture
def cli_url(fresh_database_url: str, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", fresh_database_url)
    get_settings.cache_clear()
    yield fresh_database_url
    get_settings.cache_clear()


def _create(email: str, password: str, role: str, monkeypatch: pytest.MonkeyPatch) -> int:
    monkeypatch.setattr("sys.stdin", io.StringIO(password + "\n"))
    return main(["users", "create", email, "--role", role, "--password-stdin"])


def test_create_then_token_opens_the_researcher_api(
    cli_url: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert _create("Lab@Example.org", "a long enough password", "admin", monkeypatch) == 0
    assert capsys.readouterr().out.strip() == "created admin account lab@example.org"

    assert main(["users", "token", "lab@example.org", "--name", "analysis script"]) == 0
    captured = capsys.readouterr()
    token = captured.out.strip()
    assert token.startswith("dmr_") and len(token) == 4 + 43
    assert "shown once" in captured.err

    settings = Settings(database_url=cli_url, embedded_worker=False, data_dir=tmp_path)
    with TestClient(create_app(settings)) as client:
        ok = client.get("/api/v1/admin/studies", headers={"Authorization": f"Bearer {token}"})
        assert ok.status_code == 200
        tampered = token[:-1] + ("A" if token[-1] != "A" else "B")
        bad = client.get("/api/v1/admin/studies", headers={"Authorization": f"Bearer {tampered}"})
        assert bad.status_code == 401


def test_refusals_name_the_problem(
    cli_url: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _create("short@example.org", "short", "researcher", monkeypatch) == 2
    assert "password has 5 characters; between 10 and 1024" in capsys.readouterr().err

    assert _create("dup@example.org", "a long enough password", "researcher", monkeypatch) == 0
    assert _create("DUP@example.org", "a long enough password", "researcher", monkeypatch) == 2
    assert "an account for dup@example.org already exists" in capsys.readouterr().err

    assert main(["users", "token", "nobody@example.org"]) == 2
    assert "no account for nobody@example.org" in capsys.readouterr().err

    assert _create("not-an-address", "a long enough password", "researcher", monkeypatch) == 2
    assert "is not an address" in capsys.readouterr().err


def test_the_password_prompt_asks_twice(
    cli_url: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr("sys.stdin", Terminal())
    answers = iter(["first long password", "second long password"])
    monkeypatch.setattr("getpass.getpass", lambda prompt="": next(answers))
    assert main(["users", "create", "prompt@example.org"]) == 2
    assert "the two passwords differ" in capsys.readouterr().err

    answers = iter(["same long password", "same long password"])
    assert main(["users", "create", "prompt@example.org"]) == 0
    assert "created researcher account prompt@example.org" in capsys.readouterr().out
