"""The participant API through HTTP (TestClient), on SQLite and PostgreSQL."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any

import pytest
from sqlalchemy import func, select

from service.db.models.study import (
    Answer,
    Participant,
    SessionToken,
    Stimulus,
    StimulusAllocation,
    Trial,
)

RATINGS = {"submissive": 2, "withdrawn": 1, "dominant": 4, "confident": 5}
AGREE = dict.fromkeys(RATINGS, 4)


def _answer_for(trial: dict[str, Any]) -> dict[str, int]:
    return AGREE if trial["kind"] == "attention_check" else RATINGS


def _sign_up(client: Any, slug: str, worker: str = "W1", **extra: Any) -> Any:
    body = {"platform": "prolific", "worker_id": worker, **extra}
    return client.post(f"/api/v1/studies/{slug}/sessions", json=body)


def _answer(client: Any, token: str, trial_id: int, ratings: dict, watched_ms: int = 1000) -> Any:
    return client.post(
        f"/api/v1/sessions/{token}/trials/{trial_id}/response",
        json={"ratings": ratings, "watched_ms": watched_ms},
    )


@pytest.fixture
def slug(client: Any, study_factory: Callable[..., str]) -> str:
    return study_factory(client.app.state.sessionmaker, "api", datasets=(("A", 6, 3),))


def test_the_whole_journey_stores_every_answer_once(client: Any, slug: str) -> None:
    created = _sign_up(client, slug)
    assert created.status_code == 201, created.text
    session = created.json()
    assert session["resumed"] is False
    assert len(session["token"]) >= 43  # 32 random bytes, URL-safe base64
    trials = session["trials"]
    assert [t["kind"] for t in trials].count("rating") == 3
    assert [t["kind"] for t in trials].count("attention_check") == 1
    assert [t["items"][i]["name"] for t in trials[:1] for i in range(4)] == list(RATINGS)
    assert session["next_trial_index"] == 0

    stimulus = client.get(trials[0]["stimulus_url"])
    assert stimulus.status_code == 200
    payload = stimulus.json()
    assert payload["fps"] == 30.0
    assert len(payload["joints"]) == payload["n_frames"] == 40
    assert len(payload["joints"][0]) == 16 and len(payload["joints"][0][0]) == 3
    assert "gait_id" not in payload  # participants stay blind to the gait's name

    token = session["token"]
    for trial in trials:
        response = _answer(client, token, trial["id"], _answer_for(trial))
        assert response.status_code == 201, response.text
    assert response.json()["answered"] == response.json()["total"] == 4

    done = client.post(f"/api/v1/sessions/{token}/complete")
    assert done.status_code == 200
    code = f"CODE-{slug}"
    assert done.json() == {
        "completion_code": code,
        "redirect_url": f"https://app.prolific.com/submissions/complete?cc={code}",
    }
    again = client.post(f"/api/v1/sessions/{token}/complete")
    assert again.status_code == 200 and again.json() == done.json()

    with client.app.state.sessionmaker() as db:
        mine = db.scalars(
            select(Participant).where(
                Participant.worker_id == "W1", Participant.study_id == _study_id(db, slug)
            )
        ).all()
        assert len(mine) == 1 and mine[0].status == "completed"
        n_answers = db.scalar(
            select(func.count()).select_from(Answer).where(Answer.participant_id == mine[0].id)
        )
        assert n_answers == 4
        check = db.scalars(
            select(Answer).join(Trial, Trial.id == Answer.trial_id).where(
                Answer.participant_id == mine[0].id, Trial.kind == "attention_check"
            )
        ).one()
        assert check.attention_passed is True
        # Only the token's SHA-256 is stored.
        hashes = db.scalars(
            select(SessionToken.token_hash).where(SessionToken.participant_id == mine[0].id)
        ).all()
        assert hashes == [hashlib.sha256(token.encode()).hexdigest()]


def _study_id(db: Any, slug: str) -> int:
    from service.db.models.study import Study

    return int(db.scalar(select(Study.id).where(Study.slug == slug)))


def test_a_returning_worker_resumes_with_the_same_trials(client: Any, slug: str) -> None:
    first = _sign_up(client, slug).json()
    _answer(client, first["token"], first["trials"][0]["id"], _answer_for(first["trials"][0]))
    again = _sign_up(client, slug)
    assert again.status_code == 200
    resumed = again.json()
    assert resumed["resumed"] is True
    assert [t["id"] for t in resumed["trials"]] == [t["id"] for t in first["trials"]]
    assert resumed["trials"][0]["answered"] is True
    assert resumed["trials"][0]["answer"] == _answer_for(first["trials"][0])
    assert resumed["next_trial_index"] == 1
    # A resume issues a new token; the old one keeps working (another tab of the same worker).
    assert resumed["token"] != first["token"]
    assert client.get(f"/api/v1/sessions/{first['token']}").status_code == 200
    state = client.get(f"/api/v1/sessions/{resumed['token']}")
    assert state.status_code == 200
    assert state.json()["next_trial_index"] == 1
    assert state.json()["study"]["slug"] == slug


def test_a_worker_who_completed_gets_409(client: Any, slug: str) -> None:
    session = _sign_up(client, slug).json()
    for trial in session["trials"]:
        _answer(client, session["token"], trial["id"], _answer_for(trial))
    assert client.post(f"/api/v1/sessions/{session['token']}/complete").status_code == 200
    repeat = _sign_up(client, slug)
    assert repeat.status_code == 409
    assert "already completed" in repeat.json()["detail"]


def test_the_same_worker_id_on_another_platform_is_another_participant(
    client: Any, slug: str
) -> None:
    assert _sign_up(client, slug, "SAME").status_code == 201
    other = client.post(
        f"/api/v1/studies/{slug}/sessions", json={"platform": "direct", "worker_id": "SAME"}
    )
    assert other.status_code == 201


def test_unknown_study_is_404(client: Any) -> None:
    response = _sign_up(client, "no-such-study-here")
    assert response.status_code == 404
    assert "no-such-study-here" in response.json()["detail"]


@pytest.mark.parametrize("status", ["draft", "paused", "closed"])
def test_a_study_that_is_not_open_takes_no_new_participant(
    client: Any, study_factory: Callable[..., str], status: str
) -> None:
    slug = study_factory(client.app.state.sessionmaker, status=status)
    response = _sign_up(client, slug)
    assert response.status_code == 409
    assert status in response.json()["detail"]


def test_a_paused_study_still_lets_a_session_in_progress_finish(
    client: Any, slug: str
) -> None:
    from service.db.engine import session_scope
    from service.studies.setup import set_study_status

    session = _sign_up(client, slug).json()
    with session_scope(client.app.state.sessionmaker) as db:
        set_study_status(db, slug, "paused")
    assert _sign_up(client, slug).status_code == 200  # resume allowed
    for trial in session["trials"]:
        assert _answer(client, session["token"], trial["id"], _answer_for(trial)).status_code == 201
    assert client.post(f"/api/v1/sessions/{session['token']}/complete").status_code == 200


def test_an_mturk_preview_allocates_nothing(client: Any, slug: str) -> None:
    response = client.post(
        f"/api/v1/studies/{slug}/sessions",
        json={
            "platform": "mturk",
            "worker_id": "PREVIEWER",
            "assignment_id": "ASSIGNMENT_ID_NOT_AVAILABLE",
        },
    )
    assert response.status_code == 400
    assert "preview" in response.json()["detail"]
    with client.app.state.sessionmaker() as db:
        sid = _study_id(db, slug)
        assert db.scalar(
            select(func.count()).select_from(Participant).where(Participant.study_id == sid)
        ) == 0
        assert db.scalar(
            select(func.sum(StimulusAllocation.n_allocated))
            .where(StimulusAllocation.study_id == sid)
        ) == 0


def test_mturk_completion_sends_the_worker_to_external_submit(client: Any, slug: str) -> None:
    session = client.post(
        f"/api/v1/studies/{slug}/sessions",
        json={
            "platform": "mturk",
            "worker_id": "AW1",
            "assignment_id": "ASG1",
            "hit_id": "HIT1",
            "turk_submit_to": "https://workersandbox.mturk.com",
        },
    ).json()
    for trial in session["trials"]:
        _answer(client, session["token"], trial["id"], _answer_for(trial))
    done = client.post(f"/api/v1/sessions/{session['token']}/complete").json()
    assert done["redirect_url"] == (
        "https://workersandbox.mturk.com/mturk/externalSubmit?assignmentId=ASG1"
        f"&completion_code=CODE-{slug}"
    )


def test_turk_submit_to_must_be_an_mturk_host(client: Any, slug: str) -> None:
    response = client.post(
        f"/api/v1/studies/{slug}/sessions",
        json={"platform": "mturk", "worker_id": "AW2", "turk_submit_to": "https://evil.example"},
    )
    assert response.status_code == 422
    assert "turk_submit_to" in str(response.json()["detail"])


def test_identical_answer_is_200_and_a_different_one_409_never_overwritten(
    client: Any, slug: str
) -> None:
    session = _sign_up(client, slug).json()
    token, trial = session["token"], session["trials"][0]
    ratings = _answer_for(trial)
    assert _answer(client, token, trial["id"], ratings).status_code == 201
    repeat = _answer(client, token, trial["id"], ratings, watched_ms=999)
    assert repeat.status_code == 200 and repeat.json()["duplicate"] is True
    changed = _answer(client, token, trial["id"], {**ratings, "dominant": 1})
    assert changed.status_code == 409
    assert "never overwritten" in changed.json()["detail"]
    state = client.get(f"/api/v1/sessions/{token}").json()
    assert state["trials"][0]["answer"] == ratings
    with client.app.state.sessionmaker() as db:
        stored = db.scalars(select(Answer).where(Answer.trial_id == trial["id"])).one()
        assert stored.watched_ms == 1000  # the first stored answer stays as it was


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"ratings": {**RATINGS, "happy": 3}, "watched_ms": 1}, "happy"),
        ({"ratings": {**RATINGS, "dominant": 6}, "watched_ms": 1}, "ratings.dominant"),
        ({"ratings": {**RATINGS, "dominant": 0}, "watched_ms": 1}, "ratings.dominant"),
        ({"ratings": {**RATINGS, "dominant": "3"}, "watched_ms": 1}, "dominant"),
        ({"ratings": {**RATINGS, "dominant": True}, "watched_ms": 1}, "dominant"),
        ({"ratings": {**RATINGS, "dominant": 3.5}, "watched_ms": 1}, "dominant"),
        ({"ratings": {"dominant": 3}, "watched_ms": 1}, "missing"),
        ({"ratings": RATINGS, "watched_ms": -1}, "watched_ms"),
        ({"ratings": RATINGS}, "watched_ms"),
        ({"ratings": RATINGS, "watched_ms": 1, "extra": 1}, "extra"),
    ],
)
def test_malformed_answers_are_422_naming_the_field(
    client: Any, slug: str, body: dict, field: str
) -> None:
    session = _sign_up(client, slug).json()
    trial_id = session["trials"][0]["id"]
    response = client.post(
        f"/api/v1/sessions/{session['token']}/trials/{trial_id}/response", json=body
    )
    assert response.status_code == 422, response.text
    assert field in str(response.json()["detail"])
    state = client.get(f"/api/v1/sessions/{session['token']}").json()
    assert state["trials"][0]["answered"] is False


def test_complete_is_409_while_trials_are_unanswered(client: Any, slug: str) -> None:
    session = _sign_up(client, slug).json()
    token = session["token"]
    _answer(client, token, session["trials"][0]["id"], _answer_for(session["trials"][0]))
    response = client.post(f"/api/v1/sessions/{token}/complete")
    assert response.status_code == 409
    assert "3 of 4 trials are unanswered" in response.json()["detail"]


def test_unknown_token_and_foreign_trial_are_404(client: Any, slug: str) -> None:
    one = _sign_up(client, slug, "ONE").json()
    two = _sign_up(client, slug, "TWO").json()
    foreign = _answer(client, one["token"], two["trials"][0]["id"], RATINGS)
    assert foreign.status_code == 404
    assert "not part of this session" in foreign.json()["detail"]
    assert client.get("/api/v1/sessions/" + "x" * 43).status_code == 404


def test_oversized_participant_bodies_are_413(client: Any, slug: str) -> None:
    session = _sign_up(client, slug).json()
    limit = client.app.state.settings.max_participant_body_bytes
    response = client.post(
        f"/api/v1/sessions/{session['token']}/trials/{session['trials'][0]['id']}/response",
        content=b'{"ratings": {}, "watched_ms": 1, "pad": "' + b"x" * limit + b'"}',
        headers={"content-type": "application/json"},
    )
    assert response.status_code == 413


def test_demographics_are_optional_and_validated(client: Any, slug: str) -> None:
    token = _sign_up(client, slug).json()["token"]
    ok = client.post(f"/api/v1/sessions/{token}/demographics",
                     json={"gender": "prefer_not_to_say", "age": None})
    assert ok.status_code == 200
    assert ok.json() == {"gender": "prefer_not_to_say", "age": None}
    bad = client.post(f"/api/v1/sessions/{token}/demographics", json={"age": 7})
    assert bad.status_code == 422 and "age" in str(bad.json()["detail"])
    assert client.get(f"/api/v1/sessions/{token}").json()["demographics"]["gender"] == (
        "prefer_not_to_say"
    )


def test_stimuli_of_draft_studies_are_not_served(
    client: Any, study_factory: Callable[..., str]
) -> None:
    slug = study_factory(client.app.state.sessionmaker, status="draft")
    with client.app.state.sessionmaker() as db:
        stimulus_id = db.scalars(
            select(Stimulus.id).where(Stimulus.study_id == _study_id(db, slug))
        ).first()
    response = client.get(f"/api/v1/stimuli/{stimulus_id}.json")
    assert response.status_code == 404


def test_a_direct_visitor_without_worker_id_gets_an_own_session(client: Any, slug: str) -> None:
    one = client.post(f"/api/v1/studies/{slug}/sessions", json={})
    two = client.post(f"/api/v1/studies/{slug}/sessions", json={"platform": "direct"})
    assert one.status_code == two.status_code == 201
    assert one.json()["token"] != two.json()["token"]
    prolific = client.post(f"/api/v1/studies/{slug}/sessions", json={"platform": "prolific"})
    assert prolific.status_code == 422 and "worker_id" in prolific.json()["detail"]


def test_the_public_study_description_needs_no_session(
    client: Any, slug: str, study_factory: Callable[..., str]
) -> None:
    response = client.get(f"/api/v1/studies/{slug}")
    assert response.status_code == 200
    body = response.json()
    assert body["slug"] == slug and body["status"] == "open"
    assert [item["name"] for item in body["items"]] == list(RATINGS)
    assert body["trials_per_participant"] == [4]  # subset 3 + 1 attention check
    assert "completion_code" not in body
    draft = study_factory(client.app.state.sessionmaker, status="draft")
    assert client.get(f"/api/v1/studies/{draft}").status_code == 404
