"""The participant lane against the reference routes, on SQLite and PostgreSQL.

Two apps over one database: ``lane`` (the default) and ``reference``
(``DEMEANOR_PARTICIPANT_LANE=false``, every request through the FastAPI routes). The same
journey through each must give the same answers and store the same rows; every request the lane
does not serve must get exactly the reference's answer; and a lane that would have to wait for a
lock hands the request on instead of blocking the event loop.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text, update

from service.config import Settings
from service.db.engine import session_scope
from service.db.models.study import Answer, Participant, Stimulus, Study, Trial
from service.studies.stimuli import stimulus_body
from service.studies.tokens import hash_token
from service.web.app import create_app

RATINGS = {"submissive": 2, "withdrawn": 1, "dominant": 4, "confident": 5}
AGREE = dict.fromkeys(RATINGS, 4)
# Columns that differ between two participants by construction.
_VOLATILE = {"id", "worker_id", "prolific_session_id", "started_at", "last_active_at",
             "completed_at", "received_at", "participant_id", "trial_id", "stimulus_id",
             "client_shown_at", "client_answered_at", "dataset_id", "user_agent",
             "position"}  # where the attention check falls is random


def _client(url: str, folder: Path, *, lane: bool) -> Iterator[TestClient]:
    settings = Settings(database_url=url, embedded_worker=False, data_dir=folder,
                        participant_lane=lane, warm_stimuli=False)
    with TestClient(create_app(settings)) as client:
        yield client


@pytest.fixture
def lane(migrated_url: str, tmp_path: Path) -> Iterator[TestClient]:
    yield from _client(migrated_url, tmp_path / "lane", lane=True)


@pytest.fixture
def reference(migrated_url: str, tmp_path: Path) -> Iterator[TestClient]:
    yield from _client(migrated_url, tmp_path / "reference", lane=False)


@pytest.fixture
def slug(lane: TestClient, study_factory: Callable[..., str]) -> str:
    return study_factory(lane.app.state.sessionmaker, "lane", datasets=(("A", 6, 3),))  # type: ignore[attr-defined]


def _counts(client: TestClient) -> tuple[dict[str, int], dict[str, int]]:
    database = client.app.state.participant_lane  # type: ignore[attr-defined]
    return dict(database.served), dict(database.handed_on)


def _sign_up(client: TestClient, slug: str, worker: str) -> Any:
    return client.post(f"/api/v1/studies/{slug}/sessions", json={
        "platform": "prolific", "worker_id": worker, "prolific_session_id": f"{worker}-s"})


def _answer(client: TestClient, token: str, trial: dict[str, Any], ratings: Any = None,
            **extra: Any) -> Any:
    if ratings is None:
        ratings = AGREE if trial["kind"] == "attention_check" else RATINGS
    return client.post(
        f"/api/v1/sessions/{token}/trials/{trial['id']}/response",
        json={"ratings": ratings, "watched_ms": 1500, "dropped_frames": 2,
              "client_shown_at": "2026-12-12T10:00:00+01:00", **extra},
    )


def _journey(client: TestClient, slug: str, worker: str) -> list[tuple[int, Any]]:
    """Sign up, download the bundle (gzip, identity) and each clip (three times), answer,
    complete.

    What is seen, less what differs between two participants by design (ids, which gaits).
    """
    seen: list[tuple[int, Any]] = []
    created = _sign_up(client, slug, worker)
    session = created.json()
    shape = {k: v for k, v in session.items() if k not in ("token", "trials")}
    shape["trials"] = sorted(
        (t["kind"], str(t["items"]), str(t["instruction"]), t["answered"], str(t["answer"]))
        for t in session["trials"]
    )
    seen.append((created.status_code, shape))
    clips = []
    for encoding in ("gzip", "identity"):  # the test client unpacks gzip itself
        bundle = client.get(f"/api/v1/sessions/{session['token']}/stimuli.json",
                            headers={"accept-encoding": encoding})
        clips.append(bundle.json()["stimuli"])
        seen.append((bundle.status_code, bundle.headers.get("content-encoding"),
                     sorted(bundle.headers.keys())))
    alone = [client.get(t["stimulus_url"]).json() for t in session["trials"]]
    by_id = {clip["id"]: clip for clip in alone}
    assert clips[0] == clips[1] == list(by_id.values())  # in trial order, each clip once
    assert [c["id"] for c in clips[0]] == list(dict.fromkeys(t["stimulus_id"]
                                                              for t in session["trials"]))
    for trial in session["trials"]:
        for _ in range(2):
            stimulus = client.get(trial["stimulus_url"])
            seen.append((stimulus.status_code, sorted(stimulus.headers.keys())))
        answered = _answer(client, session["token"], trial)
        seen.append((answered.status_code, {k: v for k, v in answered.json().items()
                                             if k not in ("received_at", "trial_id")}))
    done = client.post(f"/api/v1/sessions/{session['token']}/complete")
    seen.append((done.status_code, done.json()))
    return seen


def _rows(client: TestClient, worker: str) -> dict[str, Any]:
    with client.app.state.sessionmaker() as db:  # type: ignore[attr-defined]
        participant = db.scalars(select(Participant).where(Participant.worker_id == worker)).one()
        trials = db.scalars(select(Trial).where(Trial.participant_id == participant.id)
                            .order_by(Trial.position)).all()
        answers = db.scalars(select(Answer).where(Answer.participant_id == participant.id)
                             .order_by(Answer.trial_id)).all()
        # The stored JSON text itself, not only what it parses to.
        cast = "CAST(ratings AS TEXT)"
        raw = db.execute(text(f"SELECT {cast} FROM answer WHERE participant_id = :p "
                              "ORDER BY trial_id"), {"p": participant.id}).scalars().all()
        shown = [a.client_shown_at for a in answers]
    return {
        "participant": _columns(participant),
        "trials": sorted(str(_columns(t)) for t in trials),
        "answers": sorted(str(_columns(a)) for a in answers),
        "ratings_text": sorted(raw),
        "client_shown_at": shown,
        "timestamps_aware": all(a.received_at.tzinfo is not None for a in answers),
    }


def _tokenless(body: Any) -> Any:
    # A resume hands out a new token each time.
    return {k: v for k, v in body.items() if k != "token"} if isinstance(body, dict) else body


def _columns(row: Any) -> dict[str, Any]:
    return {c.key: getattr(row, c.key) for c in row.__table__.columns if c.key not in _VOLATILE}


def test_the_lane_serves_a_journey_exactly_as_the_reference_routes_do(
    lane: TestClient, reference: TestClient, slug: str
) -> None:
    through_reference = _journey(reference, slug, "REF")
    before = _counts(lane)
    through_lane = _journey(lane, slug, "LANE")
    served, handed_on = _counts(lane)

    assert through_lane == through_reference
    assert _rows(lane, "LANE") == _rows(reference, "REF")
    trials = len(through_lane[0][1]["trials"])
    # Every request of the common case was the lane's, but for the first bundle if a clip of
    # it was not cached yet (balanced allocation gave this participant other gaits than the
    # first): the reference route built the clips, and all later downloads were the lane's.
    grew = {name: served[name] - before[0][name] for name in served}
    handed = {name: handed_on[name] - before[1][name] for name in handed_on}
    assert grew == {"sign_up": 1, "bundle": grew["bundle"], "stimulus": 3 * trials,
                    "answer": trials, "complete": 1}
    assert grew["bundle"] in (1, 2) and handed == {
        "sign_up": 0, "bundle": 2 - grew["bundle"], "stimulus": 0, "answer": 0, "complete": 0}
    assert getattr(reference.app.state, "participant_lane", None) is None  # type: ignore[attr-defined]


def test_every_request_the_lane_does_not_serve_gets_the_reference_answer(
    lane: TestClient, reference: TestClient, slug: str
) -> None:
    token = _sign_up(lane, slug, "EDGE").json()["token"]
    trials = lane.get(f"/api/v1/sessions/{token}").json()["trials"]
    first, second = trials[0], trials[1]
    assert _answer(lane, token, first).status_code == 201
    bad_json = b'{"ratings": {"dominant": 4,}, "watched_ms": 1}'
    cases: list[tuple[str, Callable[[TestClient], Any]]] = [
        ("duplicate", lambda c: _answer(c, token, first)),
        ("conflict", lambda c: _answer(c, token, first, dict.fromkeys(RATINGS, 1))),
        ("unknown token", lambda c: _answer(c, "x" * 43, second)),
        ("short token", lambda c: _answer(c, "abc", second)),
        ("not this session's trial", lambda c: _answer(c, token, {**second, "id": 2**31 - 1})),
        ("trial id out of range", lambda c: _answer(c, token, {**second, "id": 2**31})),
        ("rating off the scale", lambda c: _answer(c, token, second, {**RATINGS, "dominant": 9})),
        ("unknown item", lambda c: _answer(c, token, second, {**RATINGS, "bold": 3})),
        ("extra field", lambda c: _answer(c, token, second, extra_field=1)),
        ("negative watch time", lambda c: _answer(c, token, second, watched_ms=-1)),
        ("malformed JSON", lambda c: c.post(
            f"/api/v1/sessions/{token}/trials/{second['id']}/response", content=bad_json,
            headers={"content-type": "application/json"})),
        ("no content type", lambda c: c.post(
            f"/api/v1/sessions/{token}/trials/{second['id']}/response",
            content=b'{"ratings": {}, "watched_ms": 1}')),
        ("body over the limit", lambda c: c.post(
            f"/api/v1/sessions/{token}/trials/{second['id']}/response",
            content=b'{"ratings": {}, "watched_ms": 1, "pad": "' + b"x" * 20_000 + b'"}',
            headers={"content-type": "application/json"})),
        ("unknown study", lambda c: _sign_up(c, "no-such-study", "W9")),
        ("a resume", lambda c: _sign_up(c, slug, "EDGE")),
        ("an MTurk preview", lambda c: c.post(f"/api/v1/studies/{slug}/sessions", json={
            "platform": "mturk", "worker_id": "P1",
            "assignment_id": "ASSIGNMENT_ID_NOT_AVAILABLE"})),
        ("a worker id too long", lambda c: _sign_up(c, slug, "W" * 201)),
        ("sign-up with a bad platform", lambda c: c.post(
            f"/api/v1/studies/{slug}/sessions", json={"platform": "fax", "worker_id": "W"})),
        ("completing too early", lambda c: c.post(f"/api/v1/sessions/{token}/complete")),
        ("completing an unknown session", lambda c: c.post("/api/v1/sessions/zzz/complete")),
        ("unknown stimulus", lambda c: c.get("/api/v1/stimuli/2147483647.json")),
        ("stimulus id out of range", lambda c: c.get("/api/v1/stimuli/2147483648.json")),
        ("the bundle of an unknown session", lambda c: c.get(
            "/api/v1/sessions/" + "y" * 43 + "/stimuli.json")),
    ]
    for name, send in cases:
        served_before, handed_before = _counts(lane)
        expected = send(reference)
        got = send(lane)
        assert (got.status_code, _tokenless(got.json())) == (
            expected.status_code, _tokenless(expected.json())), name
        assert got.status_code >= 200, name
        served_after, handed_after = _counts(lane)
        assert sum(handed_after.values()) == sum(handed_before.values()) + 1, name
        assert served_after == served_before, name
    # The duplicate and the conflict left the first answer as it was.
    with lane.app.state.sessionmaker() as db:  # type: ignore[attr-defined]
        stored = db.scalars(select(Answer).where(Answer.trial_id == first["id"])).all()
    assert [dict(a.ratings) for a in stored] == [AGREE if first["kind"] != "rating" else RATINGS]


def test_a_lock_held_elsewhere_never_blocks_the_loop_and_the_answer_is_stored(
    lane: TestClient, slug: str, database_kind: str
) -> None:
    """SQLite: the lane never waits for the write lock; it hands the answer on at once and the
    reference path waits for the lock in a worker thread. PostgreSQL: the lane's unit of work
    waits for the row lock itself, suspended, while the event loop answers other requests (a
    health check completes while the answer is still waiting); then the lane stores it."""
    token = _sign_up(lane, slug, "LOCK").json()["token"]
    trial = lane.get(f"/api/v1/sessions/{token}").json()["trials"][0]
    app_state = lane.app.state  # type: ignore[attr-defined]
    held, release = threading.Event(), threading.Event()

    def hold_the_lock() -> None:
        # SQLite: this process' write lock; PostgreSQL: the participant's row.
        with session_scope(app_state.sessionmaker) as db:
            if database_kind == "postgres":
                db.execute(select(Participant).where(Participant.worker_id == "LOCK")
                           .with_for_update())
            held.set()
            release.wait(20)

    holder = threading.Thread(target=hold_the_lock)
    holder.start()
    assert held.wait(10)
    _, handed_before = _counts(lane)
    answered: list[Any] = []
    answering = threading.Thread(target=lambda: answered.append(_answer(lane, token, trial)))
    answering.start()
    try:
        if database_kind == "postgres":
            _wait_for_a_lock_wait(app_state)
            # The loop is free: this request is answered while the answer waits for the lock.
            assert lane.get("/healthz").status_code == 200
            assert answering.is_alive() and not answered
        else:
            time.sleep(0.3)  # the reference path is now waiting for the write lock
    finally:
        release.set()
        holder.join(10)
        answering.join(20)
    (response,) = answered
    assert response.status_code == 201, response.text
    _, handed_after = _counts(lane)
    handed = 1 if database_kind == "sqlite" else 0
    assert handed_after["answer"] == handed_before["answer"] + handed
    with app_state.sessionmaker() as db:
        assert db.scalars(select(Answer).where(Answer.trial_id == trial["id"])).one()


def _wait_for_a_lock_wait(app_state: Any) -> None:
    """Return once some backend of this database waits for a lock (the lane's unit of work)."""
    for _ in range(200):
        with app_state.sessionmaker() as db:
            waiting = db.execute(text(
                "SELECT count(*) FROM pg_locks l JOIN pg_stat_activity a ON a.pid = l.pid "
                "WHERE NOT l.granted AND a.datname = current_database()"
            )).scalar_one()
        if waiting:
            return
        time.sleep(0.05)
    raise AssertionError("no backend started waiting for the participant's row lock")


def test_sign_ups_and_completions_off_the_common_case_are_the_references(
    lane: TestClient, slug: str
) -> None:
    state = lane.app.state  # type: ignore[attr-defined]
    # A finished session: completing it again, and signing the same worker up again.
    session = _sign_up(lane, slug, "DONE").json()
    for trial in session["trials"]:
        assert _answer(lane, session["token"], trial).status_code == 201
    assert lane.post(f"/api/v1/sessions/{session['token']}/complete").status_code == 200
    _, handed = _counts(lane)
    again = lane.post(f"/api/v1/sessions/{session['token']}/complete")
    assert again.status_code == 200 and again.json()["completion_code"] == f"CODE-{slug}"
    assert _sign_up(lane, slug, "DONE").status_code == 409
    _, after = _counts(lane)
    assert (after["complete"], after["sign_up"]) == (handed["complete"] + 1, handed["sign_up"] + 1)

    # A stale session: the next sign-up is the reference's, which releases it first.
    stale = _sign_up(lane, slug, "STALE").json()
    with session_scope(state.sessionmaker) as db:
        db.execute(update(Participant).where(Participant.worker_id == "STALE")
                   .values(last_active_at=datetime.now(UTC) - timedelta(hours=2)))
    served_before, handed_before = _counts(lane)
    assert _sign_up(lane, slug, "NEXT").status_code == 201
    served_after, handed_after = _counts(lane)
    assert handed_after["sign_up"] == handed_before["sign_up"] + 1
    assert served_after["sign_up"] == served_before["sign_up"]
    with state.sessionmaker() as db:
        status = db.scalars(select(Participant.status).where(Participant.worker_id == "STALE"))
        assert status.one() == "abandoned"
    # The released session resumes through the reference path too, and answers again.
    resumed = _sign_up(lane, slug, "STALE")
    assert resumed.status_code == 200 and resumed.json()["resumed"] is True
    assert _answer(lane, resumed.json()["token"], stale["trials"][0]).status_code == 201



def test_a_starting_server_builds_the_clips_of_open_studies_in_the_background(
    migrated_url: str, tmp_path: Path, study_factory: Callable[..., str]
) -> None:
    from service.db.engine import make_engine, make_sessionmaker
    from service.studies.stimuli import StimulusCache, warm_cache

    engine = make_engine(migrated_url)
    try:
        factory = make_sessionmaker(engine)
        open_slug = study_factory(factory, "warm", datasets=(("A", 5, 2),))
        study_factory(factory, "cold", datasets=(("A", 4, 2),), status="closed")
        cache = StimulusCache()
        built = warm_cache(factory, cache=cache)
        assert built >= 5  # every clip of every open study of this database, these 5 among them
        with factory() as db:
            ids = db.scalars(select(Stimulus.id).join(Study).where(Study.slug == open_slug))
            for stimulus_id in ids:
                assert stimulus_body(db, stimulus_id, cache=cache) is not None
        assert cache.misses == built  # ... and the bodies above were all hits
    finally:
        engine.dispose()
    settings = Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
    with TestClient(create_app(settings)) as client:
        warming = client.app.state.stimulus_warming  # type: ignore[attr-defined]
        assert warming.done.wait(120)


def test_the_lanes_json_is_byte_for_byte_the_response_models(
    lane: TestClient, slug: str
) -> None:
    """The lane serialises the session view and the acknowledgement itself (orjson); the
    routes go through SessionOut and AnswerAck. Field order and formats must not drift."""
    import orjson

    from service.db.engine import session_scope as scope
    from service.studies.sessions import AnswerOutcome, SignUp, start_session
    from service.web.routes.participant_api import answer_ack
    from service.web.schemas.participant import AnswerAck, SessionOut

    with scope(lane.app.state.sessionmaker) as db:  # type: ignore[attr-defined]
        view = start_session(db, slug, SignUp(platform="prolific", worker_id="BYTES"))
    lane_bytes = orjson.dumps(view, option=orjson.OPT_UTC_Z)
    assert lane_bytes == SessionOut.model_validate(view, from_attributes=True).model_dump_json(
    ).encode()
    for moment in (datetime(2026, 12, 12, 15, 54, 43, 247630, tzinfo=UTC),
                   datetime(2026, 12, 12, 15, 54, 43, tzinfo=UTC)):
        outcome = AnswerOutcome(created=True, trial_id=7, received_at=moment, answered=1,
                                total=4)
        ack = answer_ack(outcome)
        assert orjson.dumps(ack, option=orjson.OPT_UTC_Z) == AnswerAck(
            **ack).model_dump_json().encode()


def test_a_new_sessions_view_is_what_reading_it_back_gives(lane: TestClient, slug: str) -> None:
    """Sign-up (either path) builds the view from the values it wrote (new_session_view); a
    resume reads the rows back (session_view). Both must describe the same session."""
    from dataclasses import replace

    from service.db.engine import session_scope as scope
    from service.studies.sessions import SignUp, get_session, start_session

    with scope(lane.app.state.sessionmaker) as db:  # type: ignore[attr-defined]
        new = start_session(db, slug, SignUp(platform="prolific", worker_id="VIEW"))
    with scope(lane.app.state.sessionmaker, write=False) as db:  # type: ignore[attr-defined]
        read_back = get_session(db, new.token or "")
    assert replace(new, token=None, resumed=True) == read_back
    through_lane = _sign_up(lane, slug, "VIEW2").json()
    again = lane.get(f"/api/v1/sessions/{through_lane['token']}").json()
    assert {k: v for k, v in through_lane.items() if k not in ("token", "resumed")} == {
        k: v for k, v in again.items() if k not in ("token", "resumed")}


def test_an_answer_is_one_atomic_write_kept_only_while_the_session_is_in_progress(
    lane: TestClient, slug: str, database_kind: str
) -> None:
    """On PostgreSQL an answer's unit of work runs without a transaction of its own (its write
    is one statement), and that statement stores nothing for a session that stopped being in
    progress after the lane learnt its facts: the request is handed on. On SQLite the unit runs in
    the batch's transaction, holding the write lock from its first read, so nothing can change
    in between."""
    from service.db.repositories import lane as lane_repo
    from service.studies import sessions
    from service.web.participant_lane import LaneDatabase

    postgres = database_kind == "postgres"
    token = _sign_up(lane, slug, "ATOMIC").json()["token"]
    trials = lane.get(f"/api/v1/sessions/{token}").json()["trials"]
    app_state = lane.app.state  # type: ignore[attr-defined]
    with app_state.sessionmaker() as db:
        participant = db.scalars(
            select(Participant).where(Participant.worker_id == "ATOMIC")).one()
    database = LaneDatabase(app_state.engine)
    seen: list[bool] = []

    def answer(trial: dict[str, Any], abandon_first: bool) -> Any:
        def work(connection: Any) -> Any:
            seen.append(connection.raw.is_in_transaction() if postgres
                        else connection.connection.dbapi_connection.in_transaction)
            if abandon_first:  # what a release of stale sessions would do meanwhile
                with session_scope(app_state.sessionmaker) as db:
                    db.execute(update(Participant).where(Participant.id == participant.id)
                               .values(status="abandoned"))
            answer_in = sessions.AnswerIn(ratings=dict(RATINGS), watched_ms=1000)
            values = sessions.answer_values(trial["id"], trial["kind"], None, participant.id,
                                            dict(RATINGS), answer_in, datetime.now(UTC))
            stored = lane_repo.store_new_answer(connection, hash_token(token), values)
            return None if stored is None else trial["id"]

        return database.run(work, write=True, one_write=True)

    async def scenario() -> list[Any]:
        try:
            first = await answer(trials[0], abandon_first=False)
            second = await answer(trials[1], abandon_first=True) if postgres else None
            return [first, second]
        finally:
            await database.aclose()

    first, second = asyncio.run(scenario())
    assert first == trials[0]["id"]
    assert seen[0] is (not postgres)
    with app_state.sessionmaker() as db:
        stored = set(db.scalars(select(Answer.trial_id)
                                .where(Answer.participant_id == participant.id)).all())
    assert stored == {trials[0]["id"]}
    # PostgreSQL: handed on, and the reference path answers for the abandoned session.
    assert second is None


def test_a_session_the_lane_knows_stops_answering_when_its_token_or_study_changes(
    lane: TestClient, slug: str
) -> None:
    """The lane keeps a session's unchanging facts after its first answer, so its later answers
    are one statement; that statement must still check what can change. A closed study, a
    token revoked by resumes (``MAX_LIVE_TOKENS``) and an abandoned session are handed on to the
    reference, which refuses the first two and re-activates the third."""
    from service.studies.sessions import MAX_LIVE_TOKENS

    app_state = lane.app.state  # type: ignore[attr-defined]
    token = _sign_up(lane, slug, "KNOWN").json()["token"]
    trials = lane.get(f"/api/v1/sessions/{token}").json()["trials"]
    assert _answer(lane, token, trials[0]).status_code == 201  # the lane learns the session

    def stored() -> set[int]:
        with app_state.sessionmaker() as db:
            return set(db.scalars(select(Answer.trial_id).join(Participant).where(
                Participant.worker_id == "KNOWN")).all())

    def handed_on_answer(send: Callable[[], Any]) -> Any:
        before = _counts(lane)[1]["answer"]
        response = send()
        assert _counts(lane)[1]["answer"] == before + 1
        return response

    _set_status(app_state, slug, "closed")
    closed = handed_on_answer(lambda: _answer(lane, token, trials[1]))
    assert closed.status_code == 409, closed.json()
    _set_status(app_state, slug, "open")
    assert stored() == {trials[0]["id"]}

    for _ in range(MAX_LIVE_TOKENS):  # each resume mints a token; the first one goes
        assert _sign_up(lane, slug, "KNOWN").json()["resumed"] is True
    revoked = handed_on_answer(lambda: _answer(lane, token, trials[1]))
    assert revoked.status_code == 404, revoked.json()
    assert stored() == {trials[0]["id"]}

    current = _sign_up(lane, slug, "KNOWN").json()["token"]
    assert _answer(lane, current, trials[1]).status_code == 201  # learnt under its new token
    with session_scope(app_state.sessionmaker) as db:  # what a release of stale sessions does
        db.execute(update(Participant).where(Participant.worker_id == "KNOWN")
                   .values(status="abandoned"))
    # Handed on: the reference re-activates the session (its gaits re-counted) and stores it.
    abandoned = handed_on_answer(lambda: _answer(lane, current, trials[2]))
    assert abandoned.status_code == 201, abandoned.json()
    with app_state.sessionmaker() as db:
        assert db.scalars(select(Participant.status).where(
            Participant.worker_id == "KNOWN")).one() == "in_progress"
    assert stored() == {trials[0]["id"], trials[1]["id"], trials[2]["id"]}


def test_a_sign_up_keeps_its_sessions_facts_as_the_database_gives_them(
    lane: TestClient, slug: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The lane's sign-up keeps the new session's facts for its answers in this process, so
    its first answer reads none: they must be what the database gives (the participant, the
    items, each trial's kind and an attention check's expected answer)."""
    from service.db.repositories import lane as lane_repo
    from service.studies import lane as lane_cases
    from service.web.participant_lane import LaneDatabase

    session = _sign_up(lane, slug, "KEPT").json()
    token_hash = hash_token(session["token"])
    kept = lane_cases._sessions[token_hash]
    assert any(expected is not None for _, expected in kept.trials.values())  # a check's
    lane_cases._forget_session(token_hash)
    database = LaneDatabase(lane.app.state.engine)  # type: ignore[attr-defined]

    async def read_back() -> Any:
        try:
            await database.run(
                lambda c: lane_cases._learn_sessions(c, [token_hash]) or True, write=False)
        finally:
            await database.aclose()

    asyncio.run(read_back())
    assert lane_cases._sessions[token_hash] == kept

    # A fresh sign-up's answers: none of them reads the session's facts.
    reads: list[list[str]] = []
    real = lane_repo.sessions_facts

    def counted(connection: Any, token_hashes: list[str]) -> Any:
        reads.append(token_hashes)
        return real(connection, token_hashes)

    monkeypatch.setattr(lane_repo, "sessions_facts", counted)
    fresh = _sign_up(lane, slug, "KEPT2").json()
    served = _counts(lane)[0]["answer"]
    for trial in fresh["trials"]:
        assert _answer(lane, fresh["token"], trial).status_code == 201
    assert _counts(lane)[0]["answer"] == served + len(fresh["trials"])
    assert reads == []


def test_a_completion_marks_only_a_session_that_may_complete(
    lane: TestClient, slug: str
) -> None:
    """A completion reads its context and marks the session (on PostgreSQL in one statement):
    when it does not complete, nothing may have been written. A session with a trial
    unanswered, in a closed study or abandoned is left as it was; a finished one is marked."""
    from service.db.repositories import lane as lane_repo
    from service.web.participant_lane import LaneDatabase

    app_state = lane.app.state  # type: ignore[attr-defined]
    session = _sign_up(lane, slug, "MARK").json()
    token_hash = hash_token(session["token"])
    for trial in session["trials"][:-1]:
        assert _answer(lane, session["token"], trial).status_code == 201
    database = LaneDatabase(app_state.engine)

    def work(connection: Any) -> Any:
        found = lane_repo.complete_session(connection, token_hash, datetime.now(UTC))
        return "none" if found is None else ("marked" if found[1]() else "not marked")

    def complete() -> Any:
        async def scenario() -> Any:
            try:
                return await database.run(work, write=True, one_write=True)
            finally:
                await database.aclose()

        return asyncio.run(scenario())

    def participant() -> tuple[str, Any]:
        with app_state.sessionmaker() as db:
            row = db.execute(select(Participant.status, Participant.completed_at)
                             .where(Participant.worker_id == "MARK")).one()
        return row[0], row[1]

    def set_participant(status: str) -> None:
        with session_scope(app_state.sessionmaker) as db:
            db.execute(update(Participant).where(Participant.worker_id == "MARK")
                       .values(status=status))

    assert complete() == "none"  # a trial unanswered
    assert participant() == ("in_progress", None)
    assert _answer(lane, session["token"], session["trials"][-1]).status_code == 201
    _set_status(app_state, slug, "closed")
    assert complete() == "none"
    assert participant() == ("in_progress", None)
    _set_status(app_state, slug, "open")
    set_participant("abandoned")
    assert complete() == "none"
    assert participant() == ("abandoned", None)
    set_participant("in_progress")
    assert complete() == "marked"
    status, completed_at = participant()
    assert status == "completed" and completed_at is not None
    assert complete() == "none"  # completed already: the reference answers it


def test_a_second_first_answer_to_a_trial_inserts_nothing_and_is_handed_on(
    lane: TestClient, slug: str, database_kind: str
) -> None:
    """The first unit of work keeps its outcome; a second insert for the same trial (what a
    concurrent first answer meets) inserts nothing, so the lane hands the request on, and the
    trial keeps exactly the first answer."""
    from service.web.participant_lane import LaneDatabase

    token = _sign_up(lane, slug, "RACE").json()["token"]
    trials = lane.get(f"/api/v1/sessions/{token}").json()["trials"]
    app_state = lane.app.state  # type: ignore[attr-defined]
    with app_state.sessionmaker() as db:
        participant = db.scalars(select(Participant).where(Participant.worker_id == "RACE")).one()
    trial = trials[0]
    _store_twice(LaneDatabase(app_state.engine), trial, participant.id, hash_token(token),
                 database_kind)
    with app_state.sessionmaker() as db:
        stored = db.scalars(select(Answer).where(Answer.trial_id == trial["id"])).all()
    assert [answer.watched_ms for answer in stored] == [1111]
    # The units of work left the database usable: the API still answers the next trial.
    follow_up = lane.get(f"/api/v1/sessions/{token}").json()
    assert follow_up["next_trial_index"] == 1


def _store_twice(database: Any, trial: dict[str, Any], participant_id: int, token_hash: str,
                 database_kind: str) -> None:
    from service.db.repositories import lane as lane_repo
    from service.studies import sessions

    async def store(watched_ms: int) -> Any:
        answer_in = sessions.AnswerIn(ratings=dict(RATINGS), watched_ms=watched_ms)
        values = sessions.answer_values(
            trial["id"], trial["kind"], None, participant_id, dict(RATINGS), answer_in,
            datetime.now(UTC),
        )
        return await database.run(
            lambda c: None if lane_repo.store_new_answer(c, token_hash, values) is None
            else watched_ms,
            write=True,
        )

    async def both() -> Any:
        try:
            assert await store(1111) == 1111
            assert await store(2222) is None
            if database_kind != "postgres":
                return None
            # The lane's own connection, idle between units of work, outside any transaction.
            (connection,) = database._idle_awaiting
            assert not connection.raw.is_in_transaction()
            return connection.raw
        finally:
            await database.aclose()

    raw = asyncio.run(both())
    if raw is not None:
        assert raw.is_closed()  # closing the lane closed its connections


def test_a_connection_that_breaks_before_an_expected_error_is_dropped_not_kept(
    lane: TestClient, database_kind: str
) -> None:
    """Work that meets an expected error (the reference path answers it) is rolled back; when
    the rollback itself fails because the connection broke, the lane drops that connection and
    the next unit of work gets a new one."""
    from service.errors import Unprocessable
    from service.web.participant_lane import LaneDatabase

    app_state = lane.app.state  # type: ignore[attr-defined]
    database = LaneDatabase(app_state.engine)
    postgres = database_kind == "postgres"

    def break_then_fail(connection: Any) -> Any:
        if postgres:  # the lane's backend is killed, as a server restart would leave it
            with session_scope(app_state.sessionmaker) as db:
                db.execute(text("SELECT pg_terminate_backend(:pid)"),
                           {"pid": connection.backend_pid})
        else:
            connection.connection.dbapi_connection.close()
        raise Unprocessable("an expected error after the connection broke")

    def select_one(connection: Any) -> Any:
        raw = connection if postgres else connection.connection.dbapi_connection
        return raw.execute("SELECT 1").fetchone()[0]

    def idle() -> list[Any]:
        return database._idle_awaiting if postgres else database._idle

    async def scenario() -> None:
        try:
            assert await database.run(break_then_fail, write=True) is None
            assert idle() == []  # the broken connection was not given back
            assert await database.run(select_one, write=False) == 1
            assert len(idle()) == 1
        finally:
            await database.aclose()

    asyncio.run(scenario())


def test_a_sign_up_locks_the_study_only_for_its_facts_and_its_writes(
    lane: TestClient, slug: str, database_kind: str
) -> None:
    """On PostgreSQL the lane reads the study under its row lock, with the facts
    (``study_and_sign_up_facts``): another transaction cannot take the lock until the unit of
    work ends, and the status read is the one committed last, so a study closed before the
    lock was granted gets no allocation: the sign-up is handed on. A sign-up's writes are then
    one statement on PostgreSQL: the participant, token, trials and counters all appear
    together."""
    from service.db.repositories import lane as lane_repo
    from service.studies import lane as lane_cases
    from service.studies import sessions
    from service.web.participant_lane import LaneDatabase

    postgres = database_kind == "postgres"
    app_state = lane.app.state  # type: ignore[attr-defined]
    database = LaneDatabase(app_state.engine)
    observed: dict[str, Any] = {}

    def close_then_read(connection: Any) -> None:
        _set_status(app_state, slug, "closed")  # the researcher closes it first
        found = lane_repo.study_and_sign_up_facts(connection, slug, [("prolific", "LOCKED")],
                                                  datetime.now(UTC))
        assert found is not None
        observed["status"] = found[0].status
        with app_state.engine.connect() as other:  # the row is this unit's until it ends
            other.execute(text("SET lock_timeout = '50ms'"))
            try:
                other.execute(text("SELECT 1 FROM study WHERE slug = :s FOR UPDATE"), {"s": slug})
                observed["other_locked"] = True
            except Exception:
                observed["other_locked"] = False
        return None

    def sign_up(connection: Any) -> Any:
        request = sessions.SignUp(platform="prolific", worker_id="LOCKED",
                                  prolific_session_id="LOCKED-s", user_agent=None)
        return lane_cases.try_sign_up(connection, slug, request, datetime.now(UTC))

    async def scenario() -> tuple[Any, Any]:
        # The status changes in a thread: on SQLite they wait for the write lock, which the
        # lane's batch frees on the loop's next turn.
        try:
            if postgres:
                await database.run(close_then_read, write=True)
            else:  # SQLite's unit of work holds the write lock: nothing changes inside it
                await asyncio.to_thread(_set_status, app_state, slug, "closed")
            closed = await database.run(sign_up, write=True)
            await asyncio.to_thread(_set_status, app_state, slug, "open")
            return closed, await database.run(sign_up, write=True)
        finally:
            await database.aclose()

    closed, opened = asyncio.run(scenario())
    if postgres:
        assert observed == {"status": "closed", "other_locked": False}
    assert closed is None  # the closed study: handed on, nothing written
    assert opened is not None and len(opened.trials) == 4  # 3 gaits and the attention check
    with app_state.sessionmaker() as db:
        participant = db.scalars(select(Participant).where(Participant.worker_id == "LOCKED")
                                 ).one()
        trials = db.scalars(select(Trial).where(Trial.participant_id == participant.id)
                            .order_by(Trial.position)).all()
    counted = sum(_allocation_counts(app_state, slug))
    assert [t.id for t in trials] == [t.id for t in opened.trials]
    assert [t.position for t in trials] == [0, 1, 2, 3]
    checks = [t for t in trials if t.kind == "attention_check"]
    assert len(checks) == 1 and checks[0].attention_expected and checks[0].attention_instruction
    # Every gait shown once raised its counter once (the check shows one of them again).
    assert counted == sum(1 for t in trials if t.kind != "attention_check")


def _allocation_counts(app_state: Any, slug: str) -> list[int]:
    """``n_allocated`` of every gait of study ``slug``."""
    with app_state.sessionmaker() as db:
        return list(db.execute(text(
            "SELECT a.n_allocated FROM stimulus_allocation a JOIN study s ON s.id = a.study_id"
            " WHERE s.slug = :s"), {"s": slug}).scalars().all())


def _set_status(app_state: Any, slug: str, status: str) -> None:
    with session_scope(app_state.sessionmaker) as db:
        db.execute(update(Study).where(Study.slug == slug).values(status=status))


def _rows_touched(plan: dict[str, Any], relations: set[str]) -> int:
    """The rows of ``relations`` an EXPLAIN (ANALYZE, FORMAT JSON) plan read, filtered ones
    included; per loop, rounded (EXPLAIN's figures): about one row per probe."""
    own = 0
    if plan.get("Relation Name") in relations:
        own = (plan["Actual Rows"] + plan.get("Rows Removed by Filter", 0)) * plan["Actual Loops"]
    return own + sum(_rows_touched(child, relations) for child in plan.get("Plans", []))


def _sessions_in_bulk(
    database_url: str, study_factory: Callable[..., str], count: int
) -> tuple[Any, int]:
    """A fresh database's engine and its study's id, with ``count`` sessions in progress (none
    stale), worker 'P' || n, each with the token hash 'T' || n and 3 trials, none answered."""
    from service.db.engine import make_engine, make_sessionmaker
    from service.db.migrate import migrate

    migrate(database_url)
    engine = make_engine(database_url)
    slug = study_factory(make_sessionmaker(engine), "bulk")
    with engine.begin() as connection:
        study_id, dataset_id = connection.execute(text(
            "SELECT s.id, d.id FROM study s JOIN dataset d ON d.study_id = s.id"
            " WHERE s.slug = :slug"), {"slug": slug}).one()
        connection.execute(text(
            "INSERT INTO participant (study_id, dataset_id, platform, worker_id, status,"
            " started_at, last_active_at) SELECT :study, :dataset, 'prolific', 'P' || n,"
            " 'in_progress', now(), now() FROM generate_series(1, :count) AS n"),
            {"study": study_id, "dataset": dataset_id, "count": count})
        connection.execute(text(
            "INSERT INTO session_token (participant_id, token_hash, created_at)"
            " SELECT id, 'T' || substr(worker_id, 2), now() FROM participant"))
        connection.execute(text(
            "INSERT INTO trial (participant_id, position, kind, stimulus_id)"
            " SELECT p.id, k, 'rating', (SELECT min(id) FROM stimulus"
            "  WHERE dataset_id = :dataset) FROM participant p, generate_series(0, 2) AS k"),
            {"dataset": dataset_id})
    return engine, int(study_id)


def _rows_read_as_planned(
    engine: Any, prepare: str, execute: str, relations: set[str]
) -> list[int]:
    """The rows of ``relations`` that ``execute`` (an EXECUTE of the statement ``prepare``
    prepares) reads, planned as the lane's connections plan (generic plans; PREPARE over the
    simple protocol): first without statistics, then after ANALYZE. Each run is rolled back."""
    from service.db.awaiting import connect_awaiting

    async def rows_read(analyse: bool) -> int:
        connection = await connect_awaiting(engine, lock_timeout="2s")
        try:
            if analyse:
                await connection.raw.execute("ANALYZE")
            await connection.raw.execute(prepare)
            transaction = connection.raw.transaction()
            await transaction.start()
            plan = json.loads(await connection.raw.fetchval(
                f"EXPLAIN (ANALYZE, FORMAT JSON) {execute}"))
            await transaction.rollback()
            return _rows_touched(plan[0]["Plan"], relations)
        finally:
            await connection.aclose()

    return [asyncio.run(rows_read(analyse)) for analyse in (False, True)]


@pytest.mark.only_database("postgres")
def test_a_sign_ups_lookups_probe_the_participants_however_they_were_planned(
    fresh_database_url: str, study_factory: Callable[..., str]
) -> None:
    """PostgreSQL: the lane's connections plan the sign-up's lookups once, generically, maybe
    before the tables have statistics. The lookups of a study's participants must stay probes
    of an index, touching a row per worker asked about and one for the oldest session in
    progress, in a study of 5,000 either way: without statistics the worker probe once took the
    other index led by the study and filtered all of them (before migration 0007), and with
    them the stale check was planned as a scan of them all."""
    from service.db.repositories import lane as lane_repo

    engine, study_id = _sessions_in_bulk(fresh_database_url, study_factory, 5000)
    try:
        # P3 is found, NEW is not, and the oldest session in progress is read.
        counts = _rows_read_as_planned(
            engine, "PREPARE probed(integer, text[], text[], timestamptz) AS "
            + lane_repo._sign_up_lookups("$1", "$2", "$3", "$4"),
            f"EXECUTE probed({study_id}, ARRAY['prolific', 'prolific'], ARRAY['NEW', 'P3'],"
            " now() - interval '1 hour')", {"participant"})
        assert max(counts) <= 3, counts
    finally:
        engine.dispose()


@pytest.mark.only_database("postgres")
def test_a_sign_up_that_waited_for_the_lock_counts_what_the_holder_allocated(
    lane: TestClient, slug: str
) -> None:
    """PostgreSQL: the lock, the study and the facts are one round trip, and the study and the
    facts must still be read after the lock is granted, with a snapshot that sees what the
    previous holder committed. Another transaction holds the study's row; once the lane's
    sign-up waits for it, that transaction renames the study, raises a counter and commits. A
    single statement would have read the counts with its snapshot from before it waited; the
    lane's study must have the new title and its facts the raise."""
    from service.db.repositories import lane as lane_repo
    from service.web.participant_lane import LaneDatabase

    app_state = lane.app.state  # type: ignore[attr-defined]
    engine = app_state.engine
    database = LaneDatabase(engine)
    locked, errors = threading.Event(), []

    def hold_the_lock_then_allocate() -> None:
        try:
            with engine.connect() as holder, engine.connect() as watcher:
                holder.execute(text("SELECT 1 FROM study WHERE slug = :s FOR UPDATE"),
                               {"s": slug})
                locked.set()
                deadline = time.monotonic() + 5
                while not watcher.execute(text(  # until the lane's sign-up waits for the row
                    "SELECT count(*) FROM pg_stat_activity WHERE datname = current_database()"
                    " AND wait_event_type = 'Lock'")).scalar_one():
                    assert time.monotonic() < deadline, "the lane never waited for the lock"
                    watcher.rollback()
                    time.sleep(0.01)
                holder.execute(text("UPDATE study SET title = 'Renamed' WHERE slug = :s"),
                               {"s": slug})
                holder.execute(text(
                    "UPDATE stimulus_allocation SET n_allocated = n_allocated + 5 WHERE"
                    " stimulus_id = (SELECT min(a.stimulus_id) FROM stimulus_allocation a"
                    " JOIN study s ON s.id = a.study_id WHERE s.slug = :s)"), {"s": slug})
                holder.commit()
        except BaseException as exc:
            errors.append(exc)
            locked.set()

    def read_facts(connection: Any) -> Any:
        found = lane_repo.study_and_sign_up_facts(connection, slug, [("prolific", "WAITED")],
                                                  datetime.now(UTC))
        assert found is not None
        return found

    async def scenario() -> Any:
        try:
            return await database.run(read_facts, write=True)
        finally:
            await database.aclose()

    holder = threading.Thread(target=hold_the_lock_then_allocate)
    holder.start()
    assert locked.wait(10)
    study, facts = asyncio.run(scenario())
    holder.join(10)
    assert not errors, errors
    assert (study.title, study.status) == ("Renamed", "open")
    assert sorted(n for _, _, n in facts.counts)[-1] == 5, facts.counts


def test_sign_ups_allocated_together_are_allocated_as_one_at_a_time(
    lane: TestClient, slug: str
) -> None:
    """``try_sign_ups`` allocates a group under one lock, each sign-up on the counts the ones
    before it raised: after C's three gaits (of six, three per session), A gets the other three
    and B three more, so the counts end within one. Whoever the group cannot take is handed on
    (None) without failing the rest: the same worker twice, a worker with a session already, an
    MTurk preview, an MTurk sign-up without a worker id."""
    from service.studies import lane as lane_cases
    from service.studies import sessions
    from service.web.participant_lane import LaneDatabase

    app_state = lane.app.state  # type: ignore[attr-defined]
    known = _sign_up(lane, slug, "C").json()

    def request(worker: str | None, **extra: Any) -> Any:
        platform = extra.pop("platform", "prolific")
        return sessions.SignUp(platform=platform, worker_id=worker, user_agent=None, **extra)

    group = [request("A", prolific_session_id="A-s"), request("B"), request("A"), request("C"),
             request("P", platform="mturk", assignment_id="ASSIGNMENT_ID_NOT_AVAILABLE"),
             request(None, platform="mturk")]
    database = LaneDatabase(app_state.engine)

    async def scenario() -> Any:
        try:
            return await database.run(
                lambda c: lane_cases.try_sign_ups(c, slug, group, datetime.now(UTC)), write=True
            )
        finally:
            await database.aclose()

    views = asyncio.run(scenario())
    assert [view is not None for view in views] == [True, True, False, False, False, False]
    gaits = {worker: {t["stimulus_id"] for t in session["trials"] if t["kind"] == "rating"}
             for worker, session in (
                 ("C", known),
                 ("A", lane.get(f"/api/v1/sessions/{views[0].token}").json()),
                 ("B", lane.get(f"/api/v1/sessions/{views[1].token}").json()))}
    assert not gaits["A"] & gaits["C"]
    for view, worker in ((views[0], "A"), (views[1], "B")):  # the rows are what the view says
        read_back = lane.get(f"/api/v1/sessions/{view.token}").json()
        assert [t["id"] for t in read_back["trials"]] == [t.id for t in view.trials], worker
    with app_state.sessionmaker() as db:
        rows = db.scalars(select(Participant).join(Study).where(Study.slug == slug)).all()
    counts = _allocation_counts(app_state, slug)
    assert sorted(p.worker_id for p in rows) == ["A", "B", "C"]
    assert next(p for p in rows if p.worker_id == "A").prolific_session_id == "A-s"
    assert sorted(counts) == [1, 1, 1, 2, 2, 2]


@pytest.mark.only_database("postgres")
def test_concurrent_sign_ups_of_a_process_share_units_of_work_on_postgres(
    lane: TestClient, slug: str
) -> None:
    """PostgreSQL: sign-ups that arrive while the study's group is under way wait for the next
    group, so two waves of 12 take two units of work; every one is served, the counts end
    within one, and a sign-up cancelled while it waits does not stop the others (its own
    allocation is kept, and released as abandoned later, as a lost reply's would be)."""
    from service.studies import sessions
    from service.web.participant_lane import LaneDatabase

    app_state = lane.app.state  # type: ignore[attr-defined]
    database = LaneDatabase(app_state.engine)
    assert database.groups_sign_ups

    async def scenario() -> list[Any]:
        try:
            requests = [sessions.SignUp(platform="prolific", worker_id=f"G{k}", user_agent=None)
                        for k in range(24)]
            tasks = [asyncio.ensure_future(database.sign_up(slug, r)) for r in requests[:12]]
            for _ in range(3):  # the first group starts and waits for its connection
                await asyncio.sleep(0)
            tasks += [asyncio.ensure_future(database.sign_up(slug, r)) for r in requests[12:]]
            await asyncio.sleep(0)
            tasks[17].cancel()  # waiting in the queue: its group still runs
            return list(await asyncio.gather(*tasks, return_exceptions=True))
        finally:
            await database.aclose()

    views = asyncio.run(scenario())
    assert isinstance(views[17], asyncio.CancelledError)
    served = [view for k, view in enumerate(views) if k != 17]
    assert all(view is not None and view.token for view in served), served
    # The twelve that came while the first group ran went together into the second.
    assert (database.groups_run["sign_up"], database.requests_grouped["sign_up"]) == (2, 24)
    with app_state.sessionmaker() as db:
        workers = db.scalars(select(Participant.worker_id).join(Study).where(
            Study.slug == slug)).all()
    counts = _allocation_counts(app_state, slug)
    assert sorted(workers) == sorted(f"G{k}" for k in range(24))  # the cancelled one too
    assert max(counts) - min(counts) <= 1 and sum(counts) == 24 * 3
    assert database._group_queues == {}  # nothing kept per slug once its sign-ups are done


def _answer_request(token: str, trial: dict[str, Any], watched_ms: int = 1500,
                    ratings: dict[str, int] | None = None) -> Any:
    from service.studies import lane as lane_cases
    from service.studies import sessions

    if ratings is None:
        ratings = AGREE if trial["kind"] == "attention_check" else RATINGS
    answer_in = sessions.AnswerIn(
        ratings=dict(ratings), watched_ms=watched_ms, dropped_frames=1,
        client_shown_at=datetime(2026, 12, 12, 9, 0, tzinfo=UTC),
        client_answered_at=datetime(2026, 12, 12, 9, 0, 5, tzinfo=UTC),
    )
    return lane_cases.AnswerRequest(token, trial["id"], answer_in,
                                    datetime.now(UTC).replace(microsecond=0))


def _sessions_of(lane: TestClient, slug: str, prefix: str, count: int) -> list[Any]:
    """``count`` new sessions: (token, trials) each."""
    found = []
    for k in range(count):
        token = _sign_up(lane, slug, f"{prefix}{k}").json()["token"]
        found.append((token, lane.get(f"/api/v1/sessions/{token}").json()["trials"]))
    return found


@pytest.mark.only_database("postgres")
def test_concurrent_answers_of_a_process_share_one_statement_on_postgres(
    lane: TestClient, slug: str
) -> None:
    """PostgreSQL: answers that arrive while the process' answer groups are under way wait for
    the next group and are stored by one statement; two answers of one session are never under
    way at once (the second waits for the first one's group to end). Every answer is stored
    once, with the columns the single-answer path writes, and each outcome is its own
    request's (trial, count)."""
    from service.web.participant_lane import ANSWER_GROUPS_IN_FLIGHT, LaneDatabase

    app_state = lane.app.state  # type: ignore[attr-defined]
    database = LaneDatabase(app_state.engine)
    assert database.groups_sign_ups
    people = _sessions_of(lane, slug, "GA", 10)
    # Each session's first trial, then the first session's second trial: queued behind its
    # first answer, so it goes into a later group.
    requests = [_answer_request(token, trials[0]) for token, trials in people]
    requests.append(_answer_request(people[0][0], people[0][1][1]))

    async def scenario() -> list[Any]:
        try:
            tasks = [asyncio.ensure_future(database.store_answer(r)) for r in requests]
            return list(await asyncio.gather(*tasks))
        finally:
            await database.aclose()

    outcomes = asyncio.run(scenario())
    assert [o.trial_id for o in outcomes] == [r.trial_id for r in requests]
    assert [o.answered for o in outcomes] == [1] * 10 + [2]
    assert all(o.received_at == r.now for o, r in zip(outcomes, requests, strict=True))
    # All eleven were waiting when the first group started: it took the ten sessions, and the
    # first session's second answer waited for it (the other groups' tasks found only that
    # one, busy, and ended) and went alone into the next.
    assert ANSWER_GROUPS_IN_FLIGHT > 1
    assert (database.groups_run["answer"], database.requests_grouped["answer"]) == (2, 11)
    assert database._group_queues == {}
    with app_state.sessionmaker() as db:
        stored = {a.trial_id: a for a in db.scalars(select(Answer).where(
            Answer.trial_id.in_([r.trial_id for r in requests]))).all()}
        raw = dict(db.execute(text("SELECT trial_id, CAST(ratings AS TEXT) FROM answer")).all())
        active = dict(db.execute(select(Participant.worker_id, Participant.last_active_at)).all())
    assert sorted(stored) == sorted(r.trial_id for r in requests)
    for request in requests:
        answer = stored[request.trial_id]
        expected = RATINGS if answer.attention_passed is None else AGREE
        assert (answer.ratings, answer.watched_ms, answer.dropped_frames) == (expected, 1500, 1)
        assert raw[request.trial_id] == json.dumps(expected)  # the single path's text
        assert answer.client_shown_at == request.answer_in.client_shown_at
        assert answer.client_answered_at == request.answer_in.client_answered_at
        assert answer.received_at == request.now
    assert active["GA1"] == requests[1].now


@pytest.mark.only_database("postgres")
def test_concurrent_bundle_reads_of_a_process_share_one_statement_on_postgres(
    lane: TestClient, slug: str
) -> None:
    """PostgreSQL: the bundles' reads asked for together are one statement, and each gives
    exactly what the single read gives its token: the sessions' clips in trial order, None
    for an unknown token; a token asked for twice gets its facts twice."""
    from service.db.repositories import lane as lane_repo
    from service.web.participant_lane import LaneDatabase

    database = LaneDatabase(lane.app.state.engine)  # type: ignore[attr-defined]
    people = _sessions_of(lane, slug, "GS", 5)
    hashes = [hash_token(token) for token, _ in people]
    asked = [*hashes, "0" * 64, hashes[0]]

    async def scenario() -> tuple[list[Any], list[Any]]:
        try:
            grouped = list(await asyncio.gather(*(database.session_stimuli(h) for h in asked)))
            single = [await database.run(lambda c, h=h: lane_repo.session_stimuli(c, h),
                                         write=False) for h in asked]
            return grouped, single
        finally:
            await database.aclose()

    grouped, single = asyncio.run(scenario())
    assert (database.groups_run["bundle"], database.requests_grouped["bundle"]) == (1, 7)
    assert grouped == single
    assert grouped[5] is None and all(facts is not None for facts in grouped[:5])
    for facts, (_, trials) in zip(grouped[:5], people, strict=True):  # the session's own
        assert [stimulus_id for stimulus_id, _ in facts[3]] == [t["stimulus_id"] for t in trials]


@pytest.mark.only_database("postgres")
def test_concurrent_completions_of_a_process_share_one_statement_on_postgres(
    lane: TestClient, reference: TestClient, slug: str
) -> None:
    """PostgreSQL: completions asked for together are one statement. It marks exactly the
    sessions that may complete (every trial answered, in progress): each gets the reference's
    completion; a session with a trial unanswered, an unknown token and a malformed one are
    handed on, written nothing; the same session's second completion waits for its first and
    is handed on too (the reference answers a completed session)."""
    from service.web.participant_lane import LaneDatabase

    app_state = lane.app.state  # type: ignore[attr-defined]
    database = LaneDatabase(app_state.engine)
    people = _sessions_of(lane, slug, "GC", 5)
    for token, trials in people:
        for trial in trials[:-1] if token == people[4][0] else trials:  # GC4 leaves one
            assert _answer(lane, token, trial).status_code == 201
    tokens = [token for token, _ in people]
    asked = [*tokens, "x" * len(tokens[0]), "short", tokens[0]]

    async def scenario() -> list[Any]:
        try:
            return list(await asyncio.gather(*(database.complete(t) for t in asked)))
        finally:
            await database.aclose()

    outcomes = asyncio.run(scenario())
    assert outcomes[4:] == [None] * 4 and None not in outcomes[:4]
    assert (database.groups_run["complete"], database.requests_grouped["complete"]) == (2, 8)
    with app_state.sessionmaker() as db:
        status = dict(db.execute(select(Participant.worker_id, Participant.status)
                                 .where(Participant.worker_id.like("GC%"))).all())
        completed_at = db.scalars(select(Participant.completed_at).where(
            Participant.worker_id.like("GC%"), Participant.status == "completed")).all()
    assert status == {"GC0": "completed", "GC1": "completed", "GC2": "completed",
                      "GC3": "completed", "GC4": "in_progress"}
    assert len(completed_at) == 4 and None not in completed_at
    # Each completion is the reference's: a session completed through it gives the same.
    token, trials = _sessions_of(reference, slug, "GR", 1)[0]
    for trial in trials:
        assert _answer(reference, token, trial).status_code == 201
    expected = reference.post(f"/api/v1/sessions/{token}/complete").json()
    assert all(asdict(outcome) == expected for outcome in outcomes[:4])


_ONE_ANSWER = {"participant_id": "{participant}", "trial_id": "{trial}", "token_hash": "'T17'",
               "ratings": "'{{}}'", "watched_ms": "1", "dropped_frames": "0",
               "client_shown_at": "NULL", "client_answered_at": "NULL",
               "attention_passed": "NULL", "received_at": "now()"}
# Per statement the SQL of its parameters' values; {participant} and {trial} are P17's id and
# its first trial's, and a grouped statement's arrays hold P17's and an unknown token's.
_PROBED_STATEMENTS = {
    "_SESSIONS_STIMULI": {"token_hashes": "ARRAY['T17', 'NEW']"},
    "_COMPLETE_SESSIONS": {"token_hashes": "ARRAY['T17', 'NEW']", "now": "now()"},
    "_COMPLETE_SESSION": {"token_hash": "'T17'", "now": "now()"},
    "_STORE_ANSWER": _ONE_ANSWER,
    "_STORE_ANSWERS": {f"{name}s": f"ARRAY[{value}, NULL]" if value != "NULL" else "NULL"
                       for name, value in _ONE_ANSWER.items()}
    | {"token_hashs": "ARRAY['T17', 'NEW']", "watched_mss": "ARRAY[1, 1]"},
}


@pytest.mark.only_database("postgres")
@pytest.mark.parametrize("statement", sorted(_PROBED_STATEMENTS))
def test_a_sessions_statement_probes_its_rows_however_it_was_planned(
    fresh_database_url: str, study_factory: Callable[..., str], statement: str
) -> None:
    """PostgreSQL: the lane's connections plan each statement once, generically, maybe before
    the tables have statistics. The statements of a session (its bundle's read, its answer,
    its completion; alone and grouped) must find its rows by key among 3,000 sessions either
    way: a few rows of the tokens, participants, trials and answers. Without statistics, the
    completion's update once read every session in progress through the index led by the
    status."""
    import re

    from service.db.repositories import lane as lane_repo

    engine, _ = _sessions_in_bulk(fresh_database_url, study_factory, 3000)
    with engine.connect() as connection:
        participant, trial = connection.execute(text(
            "SELECT p.id, min(t.id) FROM participant p JOIN trial t ON t.participant_id = p.id"
            " WHERE p.worker_id = 'P17' GROUP BY p.id")).one()
        sql = lane_repo._sql(connection, getattr(lane_repo, statement))
    names: list[str] = []

    def number(found: re.Match[str]) -> str:
        if found.group(1) not in names:
            names.append(found.group(1))
        return f"${names.index(found.group(1)) + 1}"

    sql = re.sub(r"(?<!:):([a-z_]+)", number, sql)
    values = {name: value.format(participant=participant, trial=trial)
              for name, value in _PROBED_STATEMENTS[statement].items()}
    try:
        # P17: its token, its participant, its 3 trials and its answer; NEW: nothing.
        counts = _rows_read_as_planned(
            engine, f"PREPARE probed AS {sql}",
            f"EXECUTE probed({', '.join(values[name] for name in names)})",
            {"session_token", "participant", "trial", "answer"})
        assert max(counts) <= 8, counts
    finally:
        engine.dispose()


@pytest.mark.only_database("postgres")
def test_a_groups_task_stops_counting_as_in_flight_as_soon_as_it_ends(
    lane: TestClient, slug: str
) -> None:
    """PostgreSQL: a group's task left the count of groups in flight only in its done callback,
    a turn of the event loop after it ended. When every group's task of a kind ended in one
    turn, a request that arrived before their callbacks found them all counted and started no
    task, and none was left to take it: it waited for the next request of its kind, which at
    the end of a crowd's run never came (its client timed out after a minute). Now a task is
    uncounted as it ends: by the time its group's results are delivered, it is not in flight."""
    from service.web.participant_lane import LaneDatabase

    database = LaneDatabase(lane.app.state.engine)  # type: ignore[attr-defined]
    token_hash = hash_token(_sessions_of(lane, slug, "GT", 1)[0][0])

    async def scenario() -> list[tuple[bool, bool]]:
        try:
            first = asyncio.ensure_future(database.session_stimuli(token_hash))
            await asyncio.sleep(0)  # it waits in the queue; its group's task is created
            queue = database._group_queues[("bundle", "")]
            ((_, delivered),) = queue.waiting
            (task,) = queue.draining
            seen: list[tuple[bool, bool]] = []
            # Runs in the turn after the task set this result and ended, before the task's
            # own done callbacks.
            delivered.add_done_callback(
                lambda _: seen.append((task.done(), task in queue.draining)))
            assert await first is not None
            return seen
        finally:
            await database.aclose()

    assert asyncio.run(scenario()) == [(True, False)]


@pytest.mark.only_database("postgres")
def test_requests_cancelled_while_the_lane_connects_leave_it_its_connections(
    lane: TestClient,
) -> None:
    """PostgreSQL: a unit of work runs in its request's task (a clip's lookup, for one),
    which the server may cancel, also while the lane opens a connection for it. Each such
    cancellation gives its connection's slot back: more cancellations than slots leave the lane
    able to serve the next request."""
    from service.web.participant_lane import LANE_POSTGRES_CONNECTIONS, LaneDatabase

    database = LaneDatabase(lane.app.state.engine)  # type: ignore[attr-defined]

    def select_1() -> Any:
        return asyncio.ensure_future(database.run(
            lambda connection: connection.execute("SELECT 1").fetchone(), write=False))

    async def scenario() -> Any:
        try:
            for _ in range(LANE_POSTGRES_CONNECTIONS + 2):
                task = select_1()
                await asyncio.sleep(0)  # it has taken a slot and is connecting
                task.cancel()
                with pytest.raises(asyncio.CancelledError):
                    await task
            return await asyncio.wait_for(select_1(), 30)
        finally:
            await database.aclose()

    assert tuple(asyncio.run(scenario())) == (1,)


@pytest.mark.only_database("postgres")
def test_a_group_of_answers_stores_each_one_the_single_path_would(
    lane: TestClient, slug: str
) -> None:
    """PostgreSQL: in one group, the answers the single-answer statement would not store are
    handed on (None) and the others are stored: an unknown token, a trial of another session,
    ratings out of range, an answered trial, a session abandoned and a token revoked after the
    lane learnt them. A group whose statement fails hands every one of its answers on, having
    stored none."""
    from service.studies import lane as lane_cases
    from service.studies.sessions import MAX_LIVE_TOKENS
    from service.web.participant_lane import LaneDatabase

    app_state = lane.app.state  # type: ignore[attr-defined]
    people = _sessions_of(lane, slug, "GB", 8)
    for token, trials in people[5:]:  # the lane learns these sessions, then they change
        assert _answer(lane, token, trials[0]).status_code == 201
    with session_scope(app_state.sessionmaker) as db:
        db.execute(update(Participant).where(Participant.worker_id == "GB5")
                   .values(status="abandoned"))
    for _ in range(MAX_LIVE_TOKENS):  # revokes GB6's first token
        assert _sign_up(lane, slug, "GB6").json()["resumed"] is True
    requests = [
        _answer_request(people[0][0], people[0][1][0]),                 # stored
        _answer_request("x" * len(people[1][0]), people[1][1][0]),      # unknown token
        _answer_request(people[1][0], people[2][1][0]),                 # another's trial
        _answer_request(people[2][0], people[2][1][0], ratings=dict.fromkeys(RATINGS, 9)),
        _answer_request(people[3][0], people[3][1][0]),                 # stored
        _answer_request(people[7][0], people[7][1][0]),                 # answered already
        _answer_request(people[5][0], people[5][1][1]),                 # abandoned
        _answer_request(people[6][0], people[6][1][1]),                 # token revoked
        _answer_request(people[4][0], people[4][1][0]),                 # stored
    ]

    def group(work_requests: list[Any]) -> Any:
        database = LaneDatabase(app_state.engine)

        async def scenario() -> Any:
            try:
                return await database.run(
                    lambda c: lane_cases.try_store_new_answers(c, work_requests),
                    write=True, one_write=True)
            finally:
                await database.aclose()

        return asyncio.run(scenario())

    def stored() -> set[int]:
        with app_state.sessionmaker() as db:
            return set(db.scalars(select(Answer.trial_id).join(Participant).where(
                Participant.worker_id.like("GB%"))).all())

    outcomes = group(requests)
    assert [o is not None for o in outcomes] == [True, False, False, False, True, False,
                                                 False, False, True]
    expected = {people[k][1][0]["id"] for k in (0, 3, 4, 5, 6, 7)}  # three answered before
    assert stored() == expected

    # One answer the statement cannot take (watched_ms beyond an INTEGER): it fails as a
    # whole, and nothing of it is kept.
    failing = [_answer_request(people[1][0], people[1][1][0]),
               _answer_request(people[2][0], people[2][1][0], watched_ms=2**40)]
    assert group(failing) is None
    assert stored() == expected
