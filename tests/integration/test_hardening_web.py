"""Hardening of the web layer (QA report items 2, 3, 5, 13, 14, 16, 18, 23, 24).

Every test runs on SQLite and PostgreSQL (the ``client`` fixture is parametrized over both).
"""

from __future__ import annotations

import gzip
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from fastapi import APIRouter, Request
from sqlalchemy import func, select, text
from sqlalchemy.exc import DataError

from service.db.models.study import Participant, SessionToken
from service.web.deps import DbSession

RATINGS = {"submissive": 2, "withdrawn": 1, "dominant": 4, "confident": 5}
HUGE = "99999999999999999999999"


@pytest.fixture
def slug(client: Any, study_factory: Callable[..., str]) -> str:
    return study_factory(client.app.state.sessionmaker, "hard", datasets=(("A", 6, 3),))


def _sign_up(client: Any, slug: str, worker: str = "W1", **extra: Any) -> Any:
    body = {"platform": "prolific", "worker_id": worker, **extra}
    return client.post(f"/api/v1/studies/{slug}/sessions", json=body)


def _is_detail_string(response: Any) -> str:
    body = response.json()
    assert set(body) == {"detail"}, body
    assert isinstance(body["detail"], str), body
    detail: str = body["detail"]
    return detail


# ---------------------------------------------------------------- item 2: int bounds


@pytest.mark.parametrize("trial_id", [HUGE, str(2**31), "0", "-1"])
def test_out_of_range_trial_ids_are_422_not_500(client: Any, slug: str, trial_id: str) -> None:
    token = _sign_up(client, slug).json()["token"]
    response = client.post(
        f"/api/v1/sessions/{token}/trials/{trial_id}/response",
        json={"ratings": RATINGS, "watched_ms": 1},
    )
    assert response.status_code == 422, response.text
    assert "trial_id" in _is_detail_string(response)


@pytest.mark.parametrize("stimulus_id", [HUGE, str(2**31), "0"])
def test_out_of_range_stimulus_ids_are_422_not_500(client: Any, stimulus_id: str) -> None:
    response = client.get(f"/api/v1/stimuli/{stimulus_id}.json")
    assert response.status_code == 422, response.text
    assert "stimulus_id" in _is_detail_string(response)


def test_the_largest_allowed_ids_are_plain_404s(client: Any, slug: str) -> None:
    token = _sign_up(client, slug).json()["token"]
    largest = 2**31 - 1
    assert client.get(f"/api/v1/stimuli/{largest}.json").status_code == 404
    response = client.post(
        f"/api/v1/sessions/{token}/trials/{largest}/response",
        json={"ratings": RATINGS, "watched_ms": 1},
    )
    assert response.status_code == 404


# ---------------------------------------------------------------- item 3: control characters


@pytest.mark.parametrize("field", ["worker_id", "assignment_id", "hit_id", "prolific_study_id"])
@pytest.mark.parametrize("char", ["\x00", "\x07", "\x1f", "\x7f"])
def test_control_characters_in_sign_up_ids_are_422_naming_the_field(
    client: Any, slug: str, field: str, char: str
) -> None:
    body = {"platform": "prolific", "worker_id": "W9", field: f"a{char}b"}
    response = client.post(f"/api/v1/studies/{slug}/sessions", json=body)
    assert response.status_code == 422, response.text
    detail = _is_detail_string(response)
    assert f"body.{field}" in detail and "control character" in detail
    with client.app.state.sessionmaker() as db:
        assert not db.scalars(select(Participant).where(Participant.worker_id == "W9")).all()


@pytest.mark.parametrize(
    "path",
    [
        "/api/v1/studies/de%00mo",
        "/api/v1/studies/de%01mo/sessions",
        "/s/de%00mo",
        "/s/de%00mo/completed",
    ],
)
def test_control_characters_in_slugs_are_4xx_naming_the_slug(client: Any, path: str) -> None:
    response = (
        client.post(path, json={"platform": "direct"}) if path.endswith("sessions")
        else client.get(path)
    )
    assert 400 <= response.status_code < 500, response.text
    assert response.status_code != 404
    assert "slug" in response.text and "control character" in response.text


def test_control_characters_in_the_completed_page_query_change_nothing(
    client: Any, slug: str
) -> None:
    """The page ignores the worker's ids (item 16), so a NUL there reaches no database."""
    neutral = client.get(f"/s/{slug}/completed")
    response = client.get(
        f"/s/{slug}/completed", params={"platform": "direct", "worker_id": "a\x00b"}
    )
    assert response.status_code == 200
    assert response.text == neutral.text


def test_a_database_data_error_becomes_a_clear_422(client: Any) -> None:
    """The safety net: any DataError the database raises is a 4xx naming no input."""
    router = APIRouter()

    @router.get("/test-only/data-error")
    def data_error(db: DbSession) -> dict[str, str]:
        # Out of range for both databases' 32-bit integer columns... in a way each rejects:
        # PostgreSQL raises DataError itself; on SQLite the net is exercised by raising one.
        if db.get_bind().dialect.name == "postgresql":
            db.execute(text("SELECT CAST(:v AS integer)"), {"v": 2**40})
        else:
            raise DataError("SELECT 1", {}, ValueError("integer out of range"))
        return {"status": "unreachable"}

    client.app.include_router(router)
    response = client.get("/test-only/data-error")
    assert response.status_code == 422, response.text
    detail = _is_detail_string(response)
    assert "the database cannot store" in detail


# ---------------------------------------------------------------- item 5: 413 as JSON


def _too_big(limit: int) -> bytes:
    return b'{"ratings": {}, "watched_ms": 1, "pad": "' + b"x" * limit + b'"}'


def test_413_is_json_naming_the_limit_with_content_length(client: Any, slug: str) -> None:
    session = _sign_up(client, slug).json()
    limit = client.app.state.settings.max_participant_body_bytes
    response = client.post(
        f"/api/v1/sessions/{session['token']}/trials/{session['trials'][0]['id']}/response",
        content=_too_big(limit),
        headers={"content-type": "application/json"},
    )
    assert response.status_code == 413
    assert response.headers["content-type"].startswith("application/json")
    assert response.json() == {
        "detail": f"request body is larger than the limit of {limit} bytes"
    }


def test_413_is_json_naming_the_limit_without_content_length(client: Any, slug: str) -> None:
    session = _sign_up(client, slug).json()
    limit = client.app.state.settings.max_participant_body_bytes
    body = _too_big(limit)

    def chunks() -> Iterator[bytes]:
        for start in range(0, len(body), 1024):
            yield body[start : start + 1024]

    response = client.post(
        f"/api/v1/sessions/{session['token']}/trials/{session['trials'][0]['id']}/response",
        content=chunks(),
        headers={"content-type": "application/json"},
    )
    assert response.status_code == 413
    assert response.json() == {
        "detail": f"request body is larger than the limit of {limit} bytes"
    }


@pytest.mark.parametrize("streamed", [False, True])
def test_the_app_wide_limit_is_json_too(client: Any, streamed: bool) -> None:
    limit = client.app.state.settings.max_body_bytes
    body = b"x" * (limit + 1)

    def chunks() -> Iterator[bytes]:
        for start in range(0, len(body), 1 << 20):
            yield body[start : start + (1 << 20)]

    router = APIRouter()

    @router.post("/test-only/read-body")
    async def read_body(request: Request) -> dict[str, int]:
        return {"length": len(await request.body())}

    client.app.include_router(router)
    assert client.post("/test-only/read-body", content=b"x" * 10).json() == {"length": 10}
    response = client.post(
        "/test-only/read-body",
        content=chunks() if streamed else body,
        headers={"content-type": "application/json"},
    )
    assert response.status_code == 413
    assert response.json() == {
        "detail": f"request body is larger than the limit of {limit} bytes"
    }


def test_bodies_within_the_participant_limit_still_pass(client: Any, slug: str) -> None:
    session = _sign_up(client, slug).json()
    trial = session["trials"][0]
    ratings = dict.fromkeys(RATINGS, 4) if trial["kind"] == "attention_check" else RATINGS
    response = client.post(
        f"/api/v1/sessions/{session['token']}/trials/{trial['id']}/response",
        json={"ratings": ratings, "watched_ms": 1},
    )
    assert response.status_code == 201, response.text


# ---------------------------------------------------------------- item 13: one error shape


def test_validation_errors_are_one_string_naming_each_field_without_the_input(
    client: Any, slug: str
) -> None:
    long_id = "Z" * 10_000
    response = client.post(
        f"/api/v1/studies/{slug}/sessions",
        json={"platform": "nope", "worker_id": long_id},
    )
    assert response.status_code == 422
    detail = _is_detail_string(response)
    assert detail.startswith("body.")
    parts = detail.split("; ")
    assert len(parts) == 2
    assert any(p.startswith("body.platform: ") for p in parts)
    assert any(p.startswith("body.worker_id: ") and "200" in p for p in parts)
    assert "ZZZZ" not in detail and "nope" not in detail


def test_missing_body_and_missing_field_are_named(client: Any, slug: str) -> None:
    token = _sign_up(client, slug).json()["token"]
    response = client.post(f"/api/v1/sessions/{token}/trials/1/response", json={"ratings": {}})
    assert response.status_code == 422
    assert "body.watched_ms: " in _is_detail_string(response)


@pytest.mark.parametrize(
    ("content", "reason"),
    [(b'{"platform": "direct"', "not valid JSON"), (b'{"worker_id": "\xff\xfe"}', "UTF-8")],
)
def test_invalid_json_and_invalid_utf8_bodies_are_422_naming_the_body(
    client: Any, slug: str, content: bytes, reason: str
) -> None:
    response = client.post(
        f"/api/v1/studies/{slug}/sessions",
        content=content,
        headers={"content-type": "application/json"},
    )
    assert response.status_code == 422, response.text
    detail = _is_detail_string(response)
    assert detail.startswith("body: ") and reason in detail


def test_hand_written_errors_keep_their_shape(client: Any) -> None:
    response = client.get("/api/v1/studies/no-such-study")
    assert response.status_code == 404
    assert _is_detail_string(response) == "no study with slug 'no-such-study'"


# ---------------------------------------------------------------- item 14: unknown tokens


@pytest.mark.parametrize("token", ["x", "x" * 15, "x" * 43, "x" * 129, "x" * 2000, "a%00b" * 9])
def test_unknown_tokens_are_404_whatever_their_length(client: Any, token: str) -> None:
    for response in (
        client.get(f"/api/v1/sessions/{token}"),
        client.post(f"/api/v1/sessions/{token}/complete"),
        client.post(f"/api/v1/sessions/{token}/demographics", json={}),
        client.post(
            f"/api/v1/sessions/{token}/trials/1/response",
            json={"ratings": RATINGS, "watched_ms": 1},
        ),
    ):
        assert response.status_code == 404, (token[:20], response.text)
        assert _is_detail_string(response) == "unknown session token"


# ---------------------------------------------------------------- item 16: no oracle


def test_the_completed_page_reveals_nothing_about_a_worker(
    client: Any, slug: str, study_factory: Callable[..., str]
) -> None:
    done = _sign_up(client, slug, "P-DONE").json()
    for trial in done["trials"]:
        ratings = dict.fromkeys(RATINGS, 4) if trial["kind"] == "attention_check" else RATINGS
        client.post(
            f"/api/v1/sessions/{done['token']}/trials/{trial['id']}/response",
            json={"ratings": ratings, "watched_ms": 1},
        )
    assert client.post(f"/api/v1/sessions/{done['token']}/complete").status_code == 200
    pages = [
        client.get(f"/s/{slug}/completed", params={"platform": "prolific", "worker_id": worker})
        for worker in ("P-DONE", "P-NEVER-SEEN")
    ]
    assert pages[0].status_code == pages[1].status_code == 200
    assert pages[0].text == pages[1].text
    assert "You have already completed this study" not in pages[0].text
    assert "once" in pages[0].text  # it still tells a returning participant why
    closed = study_factory(client.app.state.sessionmaker, "closed", status="closed")
    refused = client.get(f"/s/{closed}/completed", params={"platform": "direct", "worker_id": "x"})
    assert refused.status_code == 403 and "not taking participants" in refused.text


# ---------------------------------------------------------------- item 18: token pile-up


def test_resumes_keep_a_bounded_number_of_live_tokens(client: Any, slug: str) -> None:
    from service.studies.sessions import MAX_LIVE_TOKENS

    signed = [_sign_up(client, slug, "P-RESUMER") for _ in range(MAX_LIVE_TOKENS + 4)]
    tokens = [response.json()["token"] for response in signed]
    with client.app.state.sessionmaker() as db:
        participant = db.scalars(
            select(Participant).where(Participant.worker_id == "P-RESUMER")
        ).one()
        live = db.scalar(
            select(func.count())
            .select_from(SessionToken)
            .where(SessionToken.participant_id == participant.id)
        )
    assert live == MAX_LIVE_TOKENS
    # The newest ones work (another tab keeps going); the oldest are revoked.
    for token in tokens[-MAX_LIVE_TOKENS:]:
        assert client.get(f"/api/v1/sessions/{token}").status_code == 200
    for token in tokens[:-MAX_LIVE_TOKENS]:
        gone = client.get(f"/api/v1/sessions/{token}")
        assert gone.status_code == 404 and gone.json()["detail"] == "unknown session token"


# ---------------------------------------------------------------- item 23: offline /docs


def test_docs_load_swagger_ui_from_this_server(client: Any) -> None:
    page = client.get("/docs")
    assert page.status_code == 200
    assert "cdn.jsdelivr.net" not in page.text and "unpkg.com" not in page.text
    assert "/static/vendor/swagger-ui/swagger-ui-bundle.js" in page.text
    assert "/static/vendor/swagger-ui/swagger-ui.css" in page.text
    assert "/openapi.json" in page.text
    script = client.get("/static/vendor/swagger-ui/swagger-ui-bundle.js")
    assert script.status_code == 200 and len(script.content) > 100_000
    assert "SwaggerUIBundle" in script.text
    css = client.get("/static/vendor/swagger-ui/swagger-ui.css")
    assert css.status_code == 200 and ".swagger-ui" in css.text
    assert client.get("/redoc").status_code == 404  # no CDN-only page is left behind


# ---------------------------------------------------------------- item 24: gzip


def test_stimulus_json_is_gzipped_for_clients_that_accept_it(client: Any, slug: str) -> None:
    url = _sign_up(client, slug).json()["trials"][0]["stimulus_url"]
    plain = client.get(url, headers={"Accept-Encoding": "identity"})
    assert "content-encoding" not in plain.headers
    zipped = client.get(url, headers={"Accept-Encoding": "gzip"})
    assert zipped.headers.get("content-encoding") == "gzip"
    assert zipped.json() == plain.json()  # httpx decodes it
    assert int(zipped.headers["content-length"]) < len(plain.content) / 2
    assert len(gzip.compress(plain.content)) < len(plain.content)


def test_tiny_answers_are_not_gzipped(client: Any) -> None:
    response = client.get("/healthz", headers={"Accept-Encoding": "gzip"})
    assert response.status_code == 200
    assert "content-encoding" not in response.headers


def test_a_revoked_token_is_404_and_its_queued_answer_goes_in_under_a_new_one(
    client: Any, slug: str
) -> None:
    """study.js's recovery: on 404 naming the token it signs the same worker up again (a
    resume: same trials, new token) and sends its queued answer under the new token."""
    from service.studies.sessions import MAX_LIVE_TOKENS

    first = _sign_up(client, slug, "P-TABS").json()
    for _ in range(MAX_LIVE_TOKENS):  # other tabs resume; the first token is revoked
        _sign_up(client, slug, "P-TABS")
    trial = next(t for t in first["trials"] if t["kind"] == "rating")
    queued = {"ratings": RATINGS, "watched_ms": 1200}
    url = "/api/v1/sessions/{token}/trials/{trial}/response"
    refused = client.post(url.format(token=first["token"], trial=trial["id"]), json=queued)
    assert refused.status_code == 404 and "token" in refused.json()["detail"]
    again = _sign_up(client, slug, "P-TABS")
    assert again.status_code == 200 and again.json()["resumed"] is True
    assert [t["id"] for t in again.json()["trials"]] == [t["id"] for t in first["trials"]]
    stored = client.post(url.format(token=again.json()["token"], trial=trial["id"]), json=queued)
    assert stored.status_code == 201, stored.text


def test_a_nul_in_other_routes_text_is_a_4xx_not_a_500(client: Any) -> None:
    """Routes without their own check (here /api/v1/characters's study) are caught by the
    DataError net on PostgreSQL and find nothing on SQLite: a 4xx either way."""
    response = client.get("/api/v1/characters", params={"level": "D", "study": "de\x00mo"})
    assert 400 <= response.status_code < 500, response.text
    _is_detail_string(response)


@pytest.mark.parametrize("streamed", [False, True])
def test_a_body_of_exactly_the_limit_is_read_and_judged_on_its_content(
    client: Any, slug: str, streamed: bool
) -> None:
    session = _sign_up(client, slug).json()
    limit = client.app.state.settings.max_participant_body_bytes
    head, tail = b'{"ratings": {}, "watched_ms": 1, "pad": "', b'"}'
    body = head + b"x" * (limit - len(head) - len(tail)) + tail
    assert len(body) == limit

    def chunks() -> Iterator[bytes]:
        yield body[: limit // 2]
        yield body[limit // 2 :]

    response = client.post(
        f"/api/v1/sessions/{session['token']}/trials/{session['trials'][0]['id']}/response",
        content=chunks() if streamed else body,
        headers={"content-type": "application/json"},
    )
    assert response.status_code == 422, response.text
    assert "body.pad: " in _is_detail_string(response)
