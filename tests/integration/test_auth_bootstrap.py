"""The first account from DEMEANOR_ADMIN_EMAIL / _PASSWORD, and the session signing key."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from sqlalchemy import func, select

from service.config import Settings
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.migrate import migrate
from service.db.models.auth import User
from service.web.app import create_app
from service.web.auth import SECRET_KEY_FILE, resolve_secret_key

PASSWORD = "a first admin password"


def _users(url: str) -> list[tuple[str, str]]:
    engine = make_engine(url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            return [(u.email, u.role) for u in session.scalars(select(User).order_by(User.id))]
    finally:
        engine.dispose()


def _start(url: str, tmp_path: Path, **extra: object) -> None:
    settings = Settings(database_url=url, embedded_worker=False, data_dir=tmp_path, **extra)
    with TestClient(create_app(settings)) as client:
        assert client.get("/healthz").status_code == 200


def test_first_admin_is_created_once_from_settings(fresh_database_url: str, tmp_path: Path) -> None:
    migrate(fresh_database_url)
    _start(fresh_database_url, tmp_path)  # no e-mail, no password: nothing, no default account
    assert _users(fresh_database_url) == []

    _start(fresh_database_url, tmp_path, admin_email="Boss@Example.org")  # no password: nothing
    assert _users(fresh_database_url) == []

    _start(fresh_database_url, tmp_path, admin_email="Boss@Example.org",
           admin_password=SecretStr(PASSWORD))
    assert _users(fresh_database_url) == [("boss@example.org", "admin")]

    # A second start with other values changes nothing: an account exists already.
    _start(fresh_database_url, tmp_path, admin_email="other@example.org",
           admin_password=SecretStr("another long password"))
    assert _users(fresh_database_url) == [("boss@example.org", "admin")]
    engine = make_engine(fresh_database_url)
    try:
        with session_scope(make_sessionmaker(engine), write=False) as session:
            assert session.scalar(select(func.count()).select_from(User)) == 1
            stored = session.scalar(select(User.password_hash))
            assert stored is not None and stored.startswith("$argon2id$")
    finally:
        engine.dispose()


def test_secret_key_is_generated_once_and_private(tmp_path: Path) -> None:
    settings = Settings(database_url="sqlite://", data_dir=tmp_path)
    first = resolve_secret_key(settings)
    second = resolve_secret_key(settings)
    assert first == second
    assert len(first) >= 32
    mode = stat.S_IMODE((tmp_path / SECRET_KEY_FILE).stat().st_mode)
    assert mode == 0o600
    other = resolve_secret_key(Settings(database_url="sqlite://", data_dir=tmp_path / "elsewhere"))
    assert other != first


def test_configured_secret_key_wins_and_must_be_long(tmp_path: Path) -> None:
    key = "k" * 40
    configured = Settings(database_url="sqlite://", data_dir=tmp_path, secret_key=SecretStr(key))
    assert resolve_secret_key(configured) == key
    assert not (tmp_path / SECRET_KEY_FILE).exists()
    short = Settings(database_url="sqlite://", data_dir=tmp_path, secret_key=SecretStr("short"))
    with pytest.raises(ValueError, match="has 5 characters; at least 32"):
        resolve_secret_key(short)


def test_workers_starting_together_agree_on_one_key(tmp_path: Path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    settings = Settings(database_url="sqlite://", data_dir=tmp_path / "shared")
    with ThreadPoolExecutor(max_workers=8) as pool:
        keys = list(pool.map(lambda _: resolve_secret_key(settings), range(16)))
    assert len(set(keys)) == 1
    assert sorted(p.name for p in (tmp_path / "shared").iterdir()) == [SECRET_KEY_FILE]


def test_a_damaged_key_file_is_reported(tmp_path: Path) -> None:
    (tmp_path / SECRET_KEY_FILE).write_text("too short\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"has 9 characters; at least 32 are required"):
        resolve_secret_key(Settings(database_url="sqlite://", data_dir=tmp_path))
