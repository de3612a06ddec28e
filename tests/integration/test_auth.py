"""Researcher authentication on SQLite and PostgreSQL: API tokens, the login form, CSRF."""

from __future__ import annotations

import hashlib
import re
import secrets
from typing import Any

import pytest
from argon2 import PasswordHasher
from sqlalchemy import select

from service.accounts import create_user, issue_token, revoke_token, verify_password
from service.db.engine import session_scope
from service.db.models.auth import ApiToken, User
from service.web.auth import SESSION_COOKIE
from service.web.routes.admin import LOGIN_REFUSED

PASSWORD = "correct horse battery staple"
PROTECTED_JSON = "/api/v1/admin/studies"


def _email() -> str:
    return f"researcher-{secrets.token_hex(4)}@example.org"


def _make_user(client: Any, *, role: str = "researcher") -> str:
    email = _email()
    with session_scope(client.app.state.sessionmaker) as session:
        create_user(session, email, PASSWORD, role=role)
    return email


def _token_for(client: Any, email: str) -> tuple[str, int]:
    with session_scope(client.app.state.sessionmaker) as session:
        issued = issue_token(session, email, name="test")
    return issued.token, issued.token_id


def _csrf(html: str) -> str:
    match = re.search(r'name="csrf_token" value="([^"]+)"', html)
    assert match, "the page carries no csrf_token field"
    return match.group(1)


def test_no_token_is_401_with_bearer_challenge(client: Any) -> None:
    response = client.get(PROTECTED_JSON)
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    assert "Bearer" in response.json()["detail"]


@pytest.mark.parametrize(
    "header",
    ["Bearer dmr_not-a-real-token", "Bearer ", "Basic dXNlcjpwYXNz", "dmr_no-scheme"],
)
def test_wrong_token_is_401(client: Any, header: str) -> None:
    response = client.get(PROTECTED_JSON, headers={"Authorization": header})
    assert response.status_code == 401


def test_valid_token_is_200_and_revoked_token_401(client: Any) -> None:
    email = _make_user(client)
    token, token_id = _token_for(client, email)
    ok = client.get(PROTECTED_JSON, headers={"Authorization": f"Bearer {token}"})
    assert ok.status_code == 200
    assert isinstance(ok.json(), list)

    with session_scope(client.app.state.sessionmaker) as session:
        revoke_token(session, token_id)
    refused = client.get(PROTECTED_JSON, headers={"Authorization": f"Bearer {token}"})
    assert refused.status_code == 401
    assert refused.json()["detail"] == "invalid or revoked API token"


def test_token_use_is_recorded(client: Any) -> None:
    email = _make_user(client)
    token, token_id = _token_for(client, email)
    response = client.get(PROTECTED_JSON, headers={"Authorization": f"Bearer {token}"})
    assert response.status_code == 200
    with session_scope(client.app.state.sessionmaker, write=False) as session:
        row = session.get(ApiToken, token_id)
        assert row is not None and row.last_used_at is not None


def test_only_hashes_are_stored(client: Any) -> None:
    email = _make_user(client)
    token, token_id = _token_for(client, email)
    with session_scope(client.app.state.sessionmaker, write=False) as session:
        user = session.scalar(select(User).where(User.email == email))
        row = session.get(ApiToken, token_id)
        assert user is not None and row is not None
        assert user.password_hash.startswith("$argon2id$")
        assert PASSWORD not in user.password_hash
        # An independent check of the stored digest: hashlib, not the project's helper.
        assert row.token_hash == hashlib.sha256(token.encode()).hexdigest()
        assert token not in (row.token_hash, row.name)
        assert verify_password(user.password_hash, PASSWORD)


def test_login_sets_cookie_and_opens_admin(client: Any) -> None:
    email = _make_user(client)
    page = client.get("/admin/login")
    assert page.status_code == 200
    assert SESSION_COOKIE in page.headers.get("set-cookie", "")
    assert "httponly" in page.headers["set-cookie"].lower()
    assert "samesite=lax" in page.headers["set-cookie"].lower()

    response = client.post(
        "/admin/login",
        data={"email": email.upper(), "password": PASSWORD, "csrf_token": _csrf(page.text)},
        follow_redirects=False,
    )
    assert response.status_code == 303
    assert response.headers["location"] == "/admin"
    home = client.get("/admin", follow_redirects=False)
    assert home.status_code == 200
    assert email in home.text
    # The session cookie also opens the researcher JSON (used by the landing page's links).
    assert client.get(PROTECTED_JSON).status_code == 200


def test_wrong_password_and_unknown_email_get_the_same_refusal(client: Any) -> None:
    email = _make_user(client)
    refusals = []
    for who, password in ((email, "wrong password here"), (_email(), PASSWORD)):
        csrf = _csrf(client.get("/admin/login").text)
        response = client.post(
            "/admin/login",
            data={"email": who, "password": password, "csrf_token": csrf},
            follow_redirects=False,
        )
        assert response.status_code == 401
        refusals.append(re.sub(r'value="[^"]*"', "", response.text))
    assert LOGIN_REFUSED in refusals[0]
    # Only the echoed e-mail and the tokens differ (removed above): the pages are identical.
    assert refusals[0] == refusals[1]
    assert client.get("/admin", follow_redirects=False).status_code == 303


@pytest.mark.parametrize("csrf", [None, "", "forged-token"])
def test_login_without_the_session_csrf_is_403(client: Any, csrf: str | None) -> None:
    email = _make_user(client)
    client.get("/admin/login")  # a session with a real CSRF token exists
    data = {"email": email, "password": PASSWORD}
    if csrf is not None:
        data["csrf_token"] = csrf
    response = client.post("/admin/login", data=data, follow_redirects=False)
    assert response.status_code == 403
    assert "csrf_token" in response.json()["detail"]
    assert client.get("/admin", follow_redirects=False).status_code == 303


def test_csrf_from_another_session_is_403(client: Any, app: Any) -> None:
    from fastapi.testclient import TestClient

    email = _make_user(client)
    with TestClient(app) as other:
        foreign = _csrf(other.get("/admin/login").text)
    client.get("/admin/login")
    response = client.post(
        "/admin/login",
        data={"email": email, "password": PASSWORD, "csrf_token": foreign},
        follow_redirects=False,
    )
    assert response.status_code == 403


def _signed_in(client: Any) -> str:
    email = _make_user(client)
    csrf = _csrf(client.get("/admin/login").text)
    response = client.post(
        "/admin/login",
        data={"email": email, "password": PASSWORD, "csrf_token": csrf},
        follow_redirects=False,
    )
    assert response.status_code == 303
    return email


def test_logout_needs_csrf_and_ends_the_session(client: Any) -> None:
    _signed_in(client)
    home = client.get("/admin")
    assert client.post("/admin/logout", data={}, follow_redirects=False).status_code == 403
    assert client.get("/admin", follow_redirects=False).status_code == 200
    out = client.post("/admin/logout", data={"csrf_token": _csrf(home.text)},
                      follow_redirects=False)
    assert out.status_code == 303
    assert out.headers["location"] == "/admin/login"
    assert client.get("/admin", follow_redirects=False).status_code == 303


def test_login_rotates_the_csrf_token(client: Any) -> None:
    before = _csrf(client.get("/admin/login").text)
    email = _make_user(client)
    client.post("/admin/login", data={"email": email, "password": PASSWORD, "csrf_token": before},
                follow_redirects=False)
    after = _csrf(client.get("/admin").text)
    assert after != before


def test_unauthenticated_admin_page_redirects_to_login_with_next(client: Any) -> None:
    response = client.get("/admin", follow_redirects=False)
    assert response.status_code == 303
    assert response.headers["location"] == "/admin/login?next=%2Fadmin"


@pytest.mark.parametrize(
    ("next_", "expected"),
    [("/admin", "/admin"), ("//evil.example/x", "/admin"), ("https://evil.example", "/admin"),
     ("/\\evil.example", "/admin")],
)
def test_login_redirect_stays_on_site(client: Any, next_: str, expected: str) -> None:
    email = _make_user(client)
    csrf = _csrf(client.get("/admin/login").text)
    response = client.post(
        "/admin/login",
        data={"email": email, "password": PASSWORD, "csrf_token": csrf, "next": next_},
        follow_redirects=False,
    )
    assert response.headers["location"] == expected


def test_outdated_hash_is_upgraded_on_sign_in(client: Any) -> None:
    from service.accounts import authenticate

    email = _email()
    weak = PasswordHasher(time_cost=1, memory_cost=8192, parallelism=1).hash(PASSWORD)
    with session_scope(client.app.state.sessionmaker) as session:
        session.add(User(email=email, role="researcher", password_hash=weak))
    with session_scope(client.app.state.sessionmaker) as session:
        user = authenticate(session, email, PASSWORD)
        assert user is not None
        assert user.password_hash != weak
        assert "m=65536" in user.password_hash
    with session_scope(client.app.state.sessionmaker, write=False) as session:
        stored = session.scalar(select(User.password_hash).where(User.email == email))
        assert stored is not None and stored != weak


def test_a_deleted_account_loses_its_session_and_tokens(client: Any) -> None:
    email = _signed_in(client)
    token, _ = _token_for(client, email)
    assert client.get("/admin", follow_redirects=False).status_code == 200
    with session_scope(client.app.state.sessionmaker) as session:
        user = session.scalar(select(User).where(User.email == email))
        assert user is not None
        session.delete(user)
    assert client.get("/admin", follow_redirects=False).status_code == 303
    response = client.get(PROTECTED_JSON, headers={"Authorization": f"Bearer {token}"})
    assert response.status_code == 401


def test_a_control_character_in_the_login_email_is_refused_on_the_page(client: Any) -> None:
    csrf = _csrf(client.get("/admin/login").text)
    response = client.post(
        "/admin/login",
        data={"email": "a\x00b@example.org", "password": PASSWORD, "csrf_token": csrf},
        follow_redirects=False,
    )
    assert response.status_code == 400
    assert response.headers["content-type"].startswith("text/html")
    assert "contains a control character" in response.text
    assert "\x00" not in response.text
