"""One participant through the real pages of the demo study, in Chromium.

The server is ``demeanor serve`` on a temp SQLite file (``live_server``). The participant
consents, skips demographics, reads the instructions and rates every clip; on the way the page is
reloaded right after an answer was given (its POST may still be in flight) and in the middle of a
clip, and the connection drops for one answer. The test ends with the completion code and then
reads the SQLite file itself: every answer is stored exactly once, with the ratings given.

Clips are 10 s long; Playwright's fake clock (``page.clock``) advances the page's time so the
player's elapsed-time pacing runs as on a real screen, only faster.
"""

from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path
from typing import Any

import pytest

from tests.browser.conftest import LiveServer, install_paused_clock

pytestmark = [pytest.mark.browser, pytest.mark.slow]

DEMO_CLIP_MS = 10_000  # the longest demo clip: 300 frames at 30 fps (service.demo)


@pytest.fixture
def context(browser: Any, live_server: LiveServer) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 900, "height": 1000})
    try:
        yield context
    finally:
        context.close()


def _step(page: Any) -> str:
    return str(page.evaluate("document.body.getAttribute('data-current-step')"))


def _wait_step(page: Any, step: str) -> None:
    page.wait_for_selector(f"#step-{step}:not([hidden])", timeout=20_000)


def _advance_until(
    page: Any, condition: str, *, step_ms: int = 500, limit_ms: int = 60_000
) -> None:
    """Move the page's clock on (timers, retries, animation) until ``condition`` holds."""
    waited = 0
    while not page.evaluate(condition):
        if waited >= limit_ms:
            raise AssertionError(f"{condition} still false after {limit_ms} ms of page time")
        page.clock.run_for(step_ms)
        page.wait_for_timeout(20)  # let real network responses arrive
        waited += step_ms


def _wait_trial_playing(page: Any) -> tuple[int, int]:
    """Wait until a trial's clip plays; return (trial id, clip number shown)."""
    _advance_until(
        page,
        "document.body.getAttribute('data-current-step') === 'trial' && "
        "document.body.getAttribute('data-player') === 'playing'",
    )
    trial_id = int(page.get_attribute("#step-trial", "data-trial-id"))
    return trial_id, int(page.inner_text("#trial-number"))


def _watch_to_the_end(page: Any) -> None:
    assert page.is_disabled("#next")
    assert page.is_disabled("#items input >> nth=0")
    page.clock.run_for(DEMO_CLIP_MS + 200)
    page.wait_for_function("document.body.getAttribute('data-player') === 'ended'")
    assert page.is_enabled("#items input >> nth=0")


def _ratings_for(page: Any, number: int) -> dict[str, int]:
    """The instructed answer on attention checks, else a pattern that varies per clip."""
    names = page.eval_on_selector_all(
        "#items fieldset", "sets => sets.map(s => s.getAttribute('data-item'))"
    )
    if page.is_visible("#attention-instruction"):
        assert "choose 'Agree' for every item" in page.inner_text("#attention-instruction")
        return dict.fromkeys(names, 4)
    return {name: 1 + (number + k) % 5 for k, name in enumerate(names)}


def _answer(page: Any, ratings: dict[str, int]) -> None:
    for name, value in ratings.items():
        page.check(f'#items fieldset[data-item="{name}"] input[value="{value}"]')
    assert page.is_enabled("#next")
    page.click("#next")


def _direct_worker_id(page: Any) -> str:
    return str(page.evaluate("localStorage.getItem('demeanor:demo:direct-id')"))


def test_participant_journey_survives_reloads_and_a_lost_connection(
    context: Any, live_server: LiveServer
) -> None:
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    # The Content-Security-Policy would report a blocked script, style or request here.
    page.on(
        "console",
        lambda message: (
            errors.append(message.text)
            if message.type == "error" and "Content Security Policy" in message.text
            else None
        ),
    )
    install_paused_clock(page)
    page.goto(f"{live_server.base_url}/s/demo")

    _wait_step(page, "consent")
    page.click("#consent-accept")
    _wait_step(page, "demographics")
    page.check("#age-undisclosed")
    page.click("#demographics-form button[type=submit]")
    _wait_step(page, "instructions")
    page.click("#instructions-form button[type=submit]")

    given: dict[int, dict[str, int]] = {}
    kinds: dict[int, str] = {}
    total = 0
    reloaded_between = reloaded_mid_clip = went_offline = False
    while True:
        trial_id, number = _wait_trial_playing(page)
        total = int(page.inner_text("#trial-total"))
        assert number == len(given) + 1, "a clip was skipped or repeated"
        assert trial_id not in given
        kinds[trial_id] = str(page.get_attribute("#step-trial", "data-trial-kind"))
        assert page.is_visible("#attention-instruction") == (kinds[trial_id] == "attention_check")

        if number == 3 and not reloaded_mid_clip:
            # Reload halfway through a clip: the same trial comes back, from its start.
            page.clock.run_for(DEMO_CLIP_MS // 2)
            page.reload()
            again_id, again_number = _wait_trial_playing(page)
            assert (again_id, again_number) == (trial_id, number)
            reloaded_mid_clip = True

        _watch_to_the_end(page)
        if number == 5 and not went_offline:
            # The answer is queued while offline and delivered when the connection is back.
            context.set_offline(True)
            ratings = _ratings_for(page, number)
            _answer(page, ratings)
            given[trial_id] = ratings
            _advance_until(
                page, "document.getElementById('status').textContent.includes('retrying')"
            )
            assert _step(page) == "trial"  # the next clip is shown while the answer waits
            context.set_offline(False)
            _advance_until(page, "document.body.getAttribute('data-pending') === '0'")
            went_offline = True
        else:
            ratings = _ratings_for(page, number)
            _answer(page, ratings)
            given[trial_id] = ratings
        if number == 2 and not reloaded_between:
            # Reload at once, while the answer's POST may still be in flight.
            page.reload()
            reloaded_between = True
        if len(given) == total:
            break

    _advance_until(page, "document.body.getAttribute('data-current-step') === 'complete'")
    code = page.inner_text("#completion-code")
    assert code == "DEMO-COMPLETE"
    # A reload on the completion page shows the code again, nothing else happens.
    page.reload()
    _advance_until(page, "document.body.getAttribute('data-current-step') === 'complete'")
    assert page.inner_text("#completion-code") == code
    assert reloaded_between and reloaded_mid_clip and went_offline
    assert errors == []

    worker_id = _direct_worker_id(page)
    with closing(sqlite3.connect(live_server.database_path)) as db:
        participant = db.execute(
            "SELECT id, status, demographics FROM participant WHERE worker_id = ?", (worker_id,)
        ).fetchall()
        assert len(participant) == 1
        participant_id, status, demographics = participant[0]
        assert status == "completed"
        assert '"age": null' in demographics
        # Each clip's own length: demo walkers are captured at 30 or 60 fps (service.demo).
        rows = db.execute(
            "SELECT a.trial_id, a.ratings, a.watched_ms, a.dropped_frames, "
            "1000.0 * s.n_frames / s.fps FROM answer a JOIN trial t ON t.id = a.trial_id "
            "JOIN stimulus s ON s.id = t.stimulus_id "
            "WHERE a.participant_id = ? ORDER BY a.trial_id",
            (participant_id,),
        ).fetchall()
        checks = db.execute(
            "SELECT t.id, t.kind, a.attention_passed FROM trial t JOIN answer a "
            "ON a.trial_id = t.id WHERE t.participant_id = ? AND t.kind = 'attention_check'",
            (participant_id,),
        ).fetchall()
        n_trials = db.execute(
            "SELECT COUNT(*) FROM trial WHERE participant_id = ?", (participant_id,)
        ).fetchone()[0]
    assert n_trials == total
    # The demo has one attention check; answered as instructed, it is flagged as passed.
    assert [(i, kind) for i, kind in kinds.items() if kind != "rating"] == [
        (checks[0][0], "attention_check")
    ]
    assert [passed for *_, passed in checks] == [1]
    assert sorted(trial_id for trial_id, *_ in rows) == sorted(given)  # each exactly once
    for trial_id, ratings_json, watched_ms, dropped_frames, clip_ms in rows:
        assert json.loads(ratings_json) == given[trial_id]
        assert watched_ms >= clip_ms - 1  # a whole viewing (ms rounded down)
        assert dropped_frames is not None and dropped_frames >= 0


def _focused(page: Any) -> dict[str, Any]:
    return dict(
        page.evaluate(
            """() => { const e = document.activeElement;
                return {tag: e.tagName.toLowerCase(), id: e.id, type: e.type || null,
                        name: e.name || null, value: e.value || null,
                        item: e.getAttribute('data-item')}; }"""
        )
    )


def _no_horizontal_scroll(page: Any) -> None:
    width = page.evaluate("document.documentElement.scrollWidth")
    assert width <= 360, f"the page is {width} px wide at a 360 px viewport"


def test_phone_width_and_keyboard_only(browser: Any, live_server: LiveServer) -> None:
    context = browser.new_context(
        viewport={"width": 360, "height": 740},
        device_scale_factor=2,
        is_mobile=True,
        has_touch=True,
    )
    try:
        page = context.new_page()
        install_paused_clock(page)
        page.goto(f"{live_server.base_url}/s/demo")
        _wait_step(page, "consent")
        _no_horizontal_scroll(page)
        page.keyboard.press("Tab")
        assert _focused(page)["id"] == "consent-accept"
        page.keyboard.press("Enter")

        _wait_step(page, "demographics")
        _no_horizontal_scroll(page)
        page.keyboard.press("Tab")
        assert _focused(page)["value"] == "prefer_not_to_say"  # the checked radio of the group
        page.keyboard.press("ArrowUp")  # radio groups move (and choose) with the arrows
        assert _focused(page)["value"] == "other"
        page.keyboard.press("Tab")
        assert _focused(page)["id"] == "age"
        page.keyboard.type("34")
        page.keyboard.press("Tab")
        page.keyboard.press("Tab")
        assert _focused(page)["tag"] == "button"
        page.keyboard.press("Enter")

        _wait_step(page, "instructions")
        page.keyboard.press("Tab")
        page.keyboard.press("Enter")

        given: dict[int, dict[str, int]] = {}
        total = None
        while total is None or len(given) < total:
            trial_id, number = _wait_trial_playing(page)
            total = int(page.inner_text("#trial-total"))
            _no_horizontal_scroll(page)
            page.clock.run_for(DEMO_CLIP_MS + 200)
            page.wait_for_function("document.body.getAttribute('data-player') === 'ended'")
            attention = page.is_visible("#attention-instruction")
            ratings: dict[str, int] = {}
            names = page.eval_on_selector_all(
                "#items fieldset", "sets => sets.map(s => s.getAttribute('data-item'))"
            )
            for k, name in enumerate(names):
                focus = _focused(page)
                # Unlocking put the focus on the first statement; Tab walks them in order.
                assert (focus["type"], focus["item"]) == ("radio", name)
                value = 4 if attention else 1 + (number + 2 * k) % 5
                if k == 1 and not attention:
                    page.keyboard.press("Space")  # choose the focused first point ...
                    for _ in range(value - 1):
                        page.keyboard.press("ArrowRight")  # ... and move along the scale
                else:
                    page.keyboard.press(str(value))  # the 1-5 keys answer the focused statement
                ratings[name] = value
                page.keyboard.press("Tab")
            assert _focused(page)["id"] == "next"
            page.keyboard.press("Enter")
            given[trial_id] = ratings

        _advance_until(page, "document.body.getAttribute('data-current-step') === 'complete'")
        _no_horizontal_scroll(page)
        assert page.inner_text("#completion-code") == "DEMO-COMPLETE"
        worker_id = _direct_worker_id(page)
    finally:
        context.close()

    with closing(sqlite3.connect(live_server.database_path)) as db:
        ((participant_id, demographics),) = db.execute(
            "SELECT id, demographics FROM participant WHERE worker_id = ?", (worker_id,)
        ).fetchall()
        stored = {
            trial_id: json.loads(ratings)
            for trial_id, ratings in db.execute(
                "SELECT trial_id, ratings FROM answer WHERE participant_id = ?", (participant_id,)
            )
        }
    assert json.loads(demographics) == {"gender": "other", "age": 34}
    assert stored == given


def test_trial_page_draws_the_figure_and_makes_the_readme_screenshot(
    browser: Any, live_server: LiveServer, tmp_path: Path
) -> None:
    """A trial mid-replay with answers chosen. With DEMEANOR_WRITE_SCREENSHOT=1 the PNG is
    also written to docs/screenshot-trial.png (the README's picture)."""
    context = browser.new_context(viewport={"width": 760, "height": 1180})
    try:
        page = context.new_page()
        install_paused_clock(page)
        page.goto(f"{live_server.base_url}/s/demo")
        page.click("#consent-accept")
        page.click("#demographics-form button[type=submit]")
        page.click("#instructions-form button[type=submit]")
        _wait_trial_playing(page)
        page.clock.run_for(DEMO_CLIP_MS + 200)
        page.wait_for_function("document.body.getAttribute('data-player') === 'ended'")
        for name, value in _ratings_for(page, 1).items():
            page.check(f'#items fieldset[data-item="{name}"] input[value="{value}"]')
        page.click("#replay")
        page.clock.run_for(DEMO_CLIP_MS * 37 // 100)
        # The canvas holds a drawn figure: enough dark "ink" pixels on the light background.
        ink = page.evaluate(
            """() => { const c = document.getElementById('stage');
                const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                let n = 0; for (let i = 0; i < d.length; i += 4) if (d[i] < 100) n++;
                return n / (c.width * c.height); }"""
        )
        assert 0.005 < ink < 0.3, ink
        shot = tmp_path / "trial.png"
        page.screenshot(path=str(shot), type="png")
    finally:
        context.close()
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) < 200_000
    if os.environ.get("DEMEANOR_WRITE_SCREENSHOT") == "1":
        target = Path(__file__).resolve().parents[2] / "docs" / "screenshot-trial.png"
        target.parent.mkdir(exist_ok=True)
        target.write_bytes(data)


def _take_every_trial(page: Any) -> int:
    """Consent, no demographics, instructions, then every clip rated; returns the count."""
    _wait_step(page, "consent")
    page.click("#consent-accept")
    page.click("#demographics-form button[type=submit]")
    page.click("#instructions-form button[type=submit]")
    answered = 0
    while True:
        _, number = _wait_trial_playing(page)
        total = int(page.inner_text("#trial-total"))
        page.clock.run_for(DEMO_CLIP_MS + 200)
        page.wait_for_function("document.body.getAttribute('data-player') === 'ended'")
        _answer(page, _ratings_for(page, number))
        answered += 1
        if answered == total:
            return answered


def test_mturk_worker_submits_the_hit_only_after_completion(
    browser: Any, live_server: LiveServer
) -> None:
    """MTurk's externalSubmit is intercepted inside the browser (nothing leaves loopback)."""
    context = browser.new_context(viewport={"width": 900, "height": 1000})
    posted: list[dict[str, Any]] = []

    def mturk(route: Any) -> None:
        posted.append(
            {
                "url": route.request.url,
                "method": route.request.method,
                "body": route.request.post_data,
            }
        )
        route.fulfill(status=200, content_type="text/html", body="<p>HIT submitted</p>")

    context.route("https://workersandbox.mturk.com/**", mturk)
    query = (
        "workerId=WBROWSER1&assignmentId=ASG1&hitId=HIT1"
        "&turkSubmitTo=https%3A%2F%2Fworkersandbox.mturk.com"
    )
    try:
        page = context.new_page()
        install_paused_clock(page)
        preview = page.goto(
            f"{live_server.base_url}/s/demo?assignmentId=ASSIGNMENT_ID_NOT_AVAILABLE"
        )
        assert preview is not None and preview.status == 200
        assert page.is_visible("text=This is a preview")
        page.goto(f"{live_server.base_url}/s/demo?{query}")
        _take_every_trial(page)
        _advance_until(page, "document.body.getAttribute('data-current-step') === 'complete'")
        assert posted == []  # nothing is submitted by itself
        assert page.is_visible("#mturk-form")
        page.click("#mturk-form button[type=submit]")
        page.wait_for_selector("text=HIT submitted")
        # Back at the link later: the worker is told they are done; no new session.
        page.goto(f"{live_server.base_url}/s/demo?{query}")
        assert page.is_visible("text=You have already completed this study")
    finally:
        context.close()
    assert len(posted) == 1
    assert posted[0]["url"] == "https://workersandbox.mturk.com/mturk/externalSubmit"
    assert posted[0]["method"] == "POST"
    assert "assignmentId=ASG1" in posted[0]["body"]
    assert "completion_code=DEMO-COMPLETE" in posted[0]["body"]


def test_prolific_participant_is_sent_back_with_the_code(
    browser: Any, live_server: LiveServer
) -> None:
    context = browser.new_context(viewport={"width": 900, "height": 1000})
    landed: list[str] = []

    def prolific(route: Any) -> None:
        landed.append(route.request.url)
        route.fulfill(status=200, content_type="text/html", body="<p>Prolific</p>")

    context.route("https://app.prolific.com/**", prolific)
    try:
        page = context.new_page()
        install_paused_clock(page)
        page.goto(f"{live_server.base_url}/s/demo?PROLIFIC_PID=PBROWSER1&STUDY_ID=S1&SESSION_ID=X1")
        _take_every_trial(page)
        _advance_until(page, "document.body.getAttribute('data-current-step') === 'complete'")
        assert page.inner_text("#completion-code") == "DEMO-COMPLETE"
        assert page.get_attribute("#redirect-link", "href") == (
            "https://app.prolific.com/submissions/complete?cc=DEMO-COMPLETE"
        )
        page.clock.run_for(5_000)  # the redirect follows a short pause to read the code
        page.wait_for_url("https://app.prolific.com/**")
    finally:
        context.close()
    assert landed == ["https://app.prolific.com/submissions/complete?cc=DEMO-COMPLETE"]
    with closing(sqlite3.connect(live_server.database_path)) as db:
        rows = db.execute(
            "SELECT platform, prolific_study_id, prolific_session_id, status FROM participant "
            "WHERE worker_id = 'PBROWSER1'"
        ).fetchall()
    assert rows == [("prolific", "S1", "X1", "completed")]


def test_lost_acknowledgements_and_server_errors_are_retried_to_exactly_once(
    browser: Any, live_server: LiveServer
) -> None:
    """Each answer reaches the server but its first acknowledgement is lost on the way back;
    the first /complete meets a 503. The page retries; the server stores every answer once
    (the retries are acknowledged as duplicates, 200) and the code appears after all."""
    context = browser.new_context(viewport={"width": 900, "height": 1000})
    seen: dict[str, list[int]] = {}
    complete_calls: list[int] = []

    def answers(route: Any) -> None:
        attempts = seen.setdefault(route.request.url, [])
        if not attempts:
            delivered = route.fetch()  # the server stores the answer...
            attempts.append(delivered.status)
            route.abort("connectionreset")  # ...and the page never hears back
            return
        delivered = route.fetch()
        attempts.append(delivered.status)
        route.fulfill(response=delivered)

    def complete(route: Any) -> None:
        complete_calls.append(len(complete_calls))
        if len(complete_calls) == 1:
            route.fulfill(status=503, content_type="application/json", body='{"detail": "busy"}')
        else:
            route.continue_()

    context.route("**/api/v1/sessions/*/trials/*/response", answers)
    context.route("**/api/v1/sessions/*/complete", complete)
    try:
        page = context.new_page()
        install_paused_clock(page)
        page.goto(f"{live_server.base_url}/s/demo")
        n_trials = _take_every_trial(page)
        _advance_until(page, "document.body.getAttribute('data-current-step') === 'complete'")
        assert page.inner_text("#completion-code") == "DEMO-COMPLETE"
        worker_id = _direct_worker_id(page)
    finally:
        context.close()
    assert len(seen) == n_trials
    for attempts in seen.values():
        assert attempts[0] == 201  # stored on the first try
        assert attempts[1:] == [200]  # the retry is acknowledged as the same answer
    assert len(complete_calls) == 2
    with closing(sqlite3.connect(live_server.database_path)) as db:
        stored = db.execute(
            "SELECT COUNT(*), COUNT(DISTINCT a.trial_id) FROM answer a "
            "JOIN participant p ON p.id = a.participant_id WHERE p.worker_id = ?",
            (worker_id,),
        ).fetchone()
    assert stored == (n_trials, n_trials)


def test_a_lost_session_token_resumes_by_worker_at_the_same_trial(
    browser: Any, live_server: LiveServer
) -> None:
    """The browser's token no longer works (damaged storage): the page signs the same worker
    up again, the API resumes their session, and the journey goes on at the same clip."""
    context = browser.new_context(viewport={"width": 900, "height": 1000})
    try:
        page = context.new_page()
        install_paused_clock(page)
        page.goto(f"{live_server.base_url}/s/demo")
        _wait_step(page, "consent")
        page.click("#consent-accept")
        page.click("#demographics-form button[type=submit]")
        page.click("#instructions-form button[type=submit]")
        first_id, _ = _wait_trial_playing(page)
        _watch_to_the_end(page)
        _answer(page, _ratings_for(page, 1))
        second_id, number = _wait_trial_playing(page)
        _advance_until(page, "document.body.getAttribute('data-pending') === '0'")
        worker_id = _direct_worker_id(page)
        key = f"demeanor:demo:direct:{worker_id}"
        page.evaluate(
            """key => { const r = JSON.parse(localStorage.getItem(key));
                r.token = 'x'.repeat(43); localStorage.setItem(key, JSON.stringify(r)); }""",
            key,
        )
        page.reload()
        again_id, again_number = _wait_trial_playing(page)
        assert (again_id, again_number) == (second_id, number) == (second_id, 2)
        token = page.evaluate("key => JSON.parse(localStorage.getItem(key)).token", key)
        assert token != "x" * 43
    finally:
        context.close()
    with closing(sqlite3.connect(live_server.database_path)) as db:
        rows = db.execute(
            "SELECT a.trial_id FROM answer a JOIN participant p ON p.id = a.participant_id "
            "WHERE p.worker_id = ?",
            (worker_id,),
        ).fetchall()
        participants = db.execute(
            "SELECT COUNT(*) FROM participant WHERE worker_id = ?", (worker_id,)
        ).fetchone()
    assert rows == [(first_id,)]
    assert participants == (1,)


def _post_json(url: str, body: dict[str, Any]) -> int:
    import urllib.error
    import urllib.request

    request = urllib.request.Request(
        url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}
    )
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return int(response.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


def _start_first_trial(page: Any, live_server: LiveServer) -> None:
    page.goto(f"{live_server.base_url}/s/demo")
    _wait_step(page, "consent")
    page.click("#consent-accept")
    page.click("#demographics-form button[type=submit]")
    page.click("#instructions-form button[type=submit]")


def _token(page: Any) -> str:
    key = f"demeanor:demo:direct:{_direct_worker_id(page)}"
    return str(page.evaluate("key => JSON.parse(localStorage.getItem(key)).token", key))


def test_an_answer_stored_elsewhere_first_is_kept_and_the_journey_goes_on(
    browser: Any, live_server: LiveServer
) -> None:
    """Another tab of the same session answered clip 1 first: the page's different answer
    gets a 409, the server's state confirms the trial is answered, and the journey moves on;
    the stored answer is the first one, never overwritten."""
    context = browser.new_context(viewport={"width": 900, "height": 1000})
    try:
        page = context.new_page()
        install_paused_clock(page)
        _start_first_trial(page, live_server)
        trial_id, _ = _wait_trial_playing(page)
        _watch_to_the_end(page)
        ratings = _ratings_for(page, 1)
        elsewhere = {name: 6 - value for name, value in ratings.items()}
        if elsewhere == ratings:  # all 3s: make them differ
            elsewhere = dict.fromkeys(ratings, 1)
        url = f"{live_server.base_url}/api/v1/sessions/{_token(page)}/trials/{trial_id}/response"
        assert _post_json(url, {"ratings": elsewhere, "watched_ms": 10_000}) == 201
        _answer(page, ratings)
        second_id, number = _wait_trial_playing(page)
        assert number == 2 and second_id != trial_id
        _advance_until(page, "document.body.getAttribute('data-pending') === '0'")
        assert _step(page) == "trial"
        worker_id = _direct_worker_id(page)
    finally:
        context.close()
    with closing(sqlite3.connect(live_server.database_path)) as db:
        stored = db.execute(
            "SELECT a.ratings FROM answer a JOIN participant p ON p.id = a.participant_id "
            "WHERE p.worker_id = ?",
            (worker_id,),
        ).fetchall()
    assert [json.loads(r) for (r,) in stored] == [elsewhere]


def test_a_study_closed_mid_journey_says_so_instead_of_looping(
    browser: Any, live_server: LiveServer
) -> None:
    context = browser.new_context(viewport={"width": 900, "height": 1000})
    try:
        page = context.new_page()
        install_paused_clock(page)
        _start_first_trial(page, live_server)
        _wait_trial_playing(page)
        _watch_to_the_end(page)
        with closing(sqlite3.connect(live_server.database_path)) as db:
            db.execute("UPDATE study SET status = 'closed' WHERE slug = 'demo'")
            db.commit()
        try:
            _answer(page, _ratings_for(page, 1))
            _advance_until(page, "document.body.getAttribute('data-current-step') === 'error'")
            assert "closed" in page.inner_text("#error-text")
            assert page.get_attribute("body", "data-pending") == "1"  # kept, not dropped
        finally:
            with closing(sqlite3.connect(live_server.database_path)) as db:
                db.execute("UPDATE study SET status = 'open' WHERE slug = 'demo'")
                db.commit()
    finally:
        context.close()


def test_declining_consent_records_nothing(browser: Any, live_server: LiveServer) -> None:
    context = browser.new_context(viewport={"width": 360, "height": 740})
    try:
        page = context.new_page()
        page.goto(f"{live_server.base_url}/s/demo?PROLIFIC_PID=PDECLINE")
        _wait_step(page, "consent")
        page.click("#consent-decline")
        _wait_step(page, "declined")
        assert "nothing was recorded" in page.inner_text("#step-declined")
    finally:
        context.close()
    with closing(sqlite3.connect(live_server.database_path)) as db:
        found = db.execute("SELECT COUNT(*) FROM participant WHERE worker_id = 'PDECLINE'")
        assert found.fetchone() == (0,)


def test_a_worker_returning_in_another_browser_resumes_where_they_were(
    browser: Any, live_server: LiveServer
) -> None:
    """Prolific participant answers two clips, then opens the link in a fresh browser (no
    local state): after consent they are at clip 3 of the same session."""
    link = f"{live_server.base_url}/s/demo?PROLIFIC_PID=PTWOBROWSERS&STUDY_ID=S&SESSION_ID=X"
    first = browser.new_context(viewport={"width": 900, "height": 1000})
    second = browser.new_context(viewport={"width": 900, "height": 1000})
    try:
        page = first.new_page()
        install_paused_clock(page)
        page.goto(link)
        _wait_step(page, "consent")
        page.click("#consent-accept")
        page.click("#demographics-form button[type=submit]")
        page.click("#instructions-form button[type=submit]")
        answered = []
        for number in (1, 2):
            trial_id, _ = _wait_trial_playing(page)
            _watch_to_the_end(page)
            _answer(page, _ratings_for(page, number))
            answered.append(trial_id)
        third_id, _ = _wait_trial_playing(page)
        _advance_until(page, "document.body.getAttribute('data-pending') === '0'")
        total = int(page.inner_text("#trial-total"))

        other = second.new_page()
        install_paused_clock(other)
        other.goto(link)
        _wait_step(other, "consent")
        other.click("#consent-accept")
        other.click("#demographics-form button[type=submit]")
        other.click("#instructions-form button[type=submit]")
        resumed_id, number = _wait_trial_playing(other)
        assert (resumed_id, number) == (third_id, 3)
        assert int(other.inner_text("#trial-total")) == total
        assert other.evaluate("document.getElementById('progress').value") == 2
    finally:
        first.close()
        second.close()
    with closing(sqlite3.connect(live_server.database_path)) as db:
        participants = db.execute(
            "SELECT COUNT(*) FROM participant WHERE worker_id = 'PTWOBROWSERS'"
        ).fetchone()
    assert participants == (1,)


def _clip_requests(page: Any) -> dict[str, list[str]]:
    seen: dict[str, list[str]] = {"bundle": [], "clip": []}

    def record(request: Any) -> None:
        if request.url.endswith("/stimuli.json") and "/sessions/" in request.url:
            seen["bundle"].append(request.url)
        elif "/api/v1/stimuli/" in request.url:
            seen["clip"].append(request.url)

    page.on("request", record)
    return seen


def _through_two_trials(page: Any, live_server: LiveServer) -> None:
    install_paused_clock(page)
    page.goto(f"{live_server.base_url}/s/demo")
    _wait_step(page, "consent")
    page.click("#consent-accept")
    _wait_step(page, "demographics")
    page.click("#demographics-form button[type=submit]")
    _wait_step(page, "instructions")
    page.click("#instructions-form button[type=submit]")
    for number in (1, 2):
        _, shown = _wait_trial_playing(page)
        assert shown == number
        _watch_to_the_end(page)
        _answer(page, _ratings_for(page, number))


def test_the_page_downloads_the_sessions_clips_once_in_one_bundle(
    context: Any, live_server: LiveServer
) -> None:
    page = context.new_page()
    seen = _clip_requests(page)
    _through_two_trials(page, live_server)
    _wait_trial_playing(page)
    assert len(seen["bundle"]) == 1 and seen["clip"] == []


def test_without_the_bundle_each_trial_downloads_its_own_clip(
    context: Any, live_server: LiveServer
) -> None:
    context.route("**/api/v1/sessions/*/stimuli.json", lambda route: route.abort())
    page = context.new_page()
    seen = _clip_requests(page)
    _through_two_trials(page, live_server)
    _wait_trial_playing(page)
    assert len(seen["bundle"]) == 1
    assert len(seen["clip"]) >= 3  # the clips of the three trials shown (and a prefetch)
