"""Server-rendered participant pages through the real app, on SQLite and PostgreSQL.

Studies are committed for real (the ``client`` app sees only committed rows), each under its own
slug, and the tests count only their own rows.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from service.core.study.design import DEFAULT_ITEMS, default_attention_check
from service.db.engine import make_engine, make_sessionmaker, session_scope
from service.db.models.study import Dataset, Participant, StimulusAllocation, Study

HOSTILE = '"><script>alert(1)</script><img src=x onerror=alert(2)>'
ESCAPED = "&#34;&gt;&lt;script&gt;alert(1)&lt;/script&gt;&lt;img src=x onerror=alert(2)&gt;"


@dataclass(frozen=True)
class SeededStudy:
    slug: str
    study_id: int
    dataset_id: int


@pytest.fixture
def committed(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated_url)
    try:
        yield make_sessionmaker(engine)
    finally:
        engine.dispose()


@pytest.fixture
def make_study(
    committed: sessionmaker[Session], unique_slug: Callable[[str], str]
) -> Callable[..., SeededStudy]:
    def make(
        status: str = "open", text: str = "Plain text", item_label: str | None = None
    ) -> SeededStudy:
        items = [item.to_json() for item in DEFAULT_ITEMS]
        if item_label is not None:
            items[2]["label"] = item_label
        slug = unique_slug("pages")
        with session_scope(committed) as session:
            study = Study(
                slug=slug,
                title=f"Title {text}",
                description=f"Description {text}",
                status=status,
                consent_text=f"Consent {text}",
                instructions_text=f"Instructions {text}",
                items=items,
                attention_checks=[default_attention_check().to_json()],
                completion_code="CODE-123",
            )
            session.add(study)
            session.flush()
            dataset = Dataset(study_id=study.id, name="CMU", subset_size=6)
            session.add(dataset)
            session.flush()
            return SeededStudy(slug, study.id, dataset.id)

    return make


def _page_config(body: str) -> dict[str, Any]:
    match = re.search(
        r'<script type="application/json" id="study-config">(.*?)</script>', body, re.S
    )
    assert match is not None, body[:500]
    return dict(json.loads(match.group(1)))


def _participants(committed: sessionmaker[Session], study_id: int) -> int:
    with committed() as session:
        return int(
            session.scalar(
                select(func.count())
                .select_from(Participant)
                .where(Participant.study_id == study_id)
            )
            or 0
        )


def test_direct_entry_renders_the_journey(
    client: Any, make_study: Callable[..., SeededStudy]
) -> None:
    seeded = make_study()
    response = client.get(f"/s/{seeded.slug}")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    assert response.headers["cache-control"] == "no-store"
    body = response.text
    for text in ("Title Plain text", "Consent Plain text", "Instructions Plain text"):
        assert text in body
    config = _page_config(body)
    assert config["platform"] == "direct"
    assert config["worker_id"] is None
    assert config["api"]["sessions"] == f"/api/v1/studies/{seeded.slug}/sessions"
    assert [item["name"] for item in config["items"]] == [
        "submissive",
        "withdrawn",
        "dominant",
        "confident",
    ]
    assert config["items"][0]["anchors"][0] == "Strongly disagree"
    assert 'src="/static/js/study.js"' in body
    policy = response.headers["content-security-policy"]
    assert "script-src 'self';" in policy
    assert "frame-ancestors 'self' https://www.mturk.com https://workersandbox.mturk.com" in policy
    assert response.headers["x-content-type-options"] == "nosniff"


def test_hostile_study_texts_and_worker_ids_are_escaped(
    client: Any, make_study: Callable[..., SeededStudy]
) -> None:
    seeded = make_study(text=HOSTILE, item_label=HOSTILE)
    response = client.get(
        f"/s/{seeded.slug}", params={"PROLIFIC_PID": HOSTILE, "STUDY_ID": HOSTILE}
    )
    assert response.status_code == 200
    body = response.text
    assert "<script>alert" not in body
    assert "<img src=x" not in body
    # The texts are there, escaped, where the participant reads them...
    for prefix in ("Title ", "Consent ", "Instructions "):
        assert prefix + ESCAPED in body
    # ...and the ids and the item label reach study.js intact through inert JSON.
    config = _page_config(body)
    assert config["worker_id"] == HOSTILE
    assert config["platform_ids"]["prolific_study_id"] == HOSTILE
    assert config["items"][2]["label"] == HOSTILE


def test_mturk_preview_shows_the_description_and_allocates_nothing(
    client: Any, make_study: Callable[..., SeededStudy], committed: sessionmaker[Session]
) -> None:
    seeded = make_study(text=HOSTILE)
    response = client.get(
        f"/s/{seeded.slug}",
        params={"assignmentId": "ASSIGNMENT_ID_NOT_AVAILABLE", "hitId": "H1"},
    )
    assert response.status_code == 200
    assert "This is a preview" in response.text
    assert "Description &#34;&gt;&lt;script&gt;" in response.text
    assert "study-config" not in response.text  # no journey, so no session can start
    assert "You will watch 6 short animations" in response.text
    assert _participants(committed, seeded.study_id) == 0
    with committed() as session:
        allocated = session.scalar(
            select(func.coalesce(func.sum(StimulusAllocation.n_allocated), 0)).where(
                StimulusAllocation.study_id == seeded.study_id
            )
        )
    assert allocated == 0


def test_mturk_assignment_carries_ids_and_the_submit_url(
    client: Any, make_study: Callable[..., SeededStudy]
) -> None:
    seeded = make_study()
    response = client.get(
        f"/s/{seeded.slug}",
        params={
            "workerId": "W1",
            "assignmentId": "A1",
            "hitId": "H1",
            "turkSubmitTo": "https://workersandbox.mturk.com",
        },
    )
    config = _page_config(response.text)
    assert config["platform"] == "mturk"
    assert config["worker_id"] == "W1"
    assert config["platform_ids"] == {
        "assignment_id": "A1",
        "hit_id": "H1",
        "turk_submit_to": "https://workersandbox.mturk.com",
    }
    assert config["mturk_submit_url"] == "https://workersandbox.mturk.com/mturk/externalSubmit"


def test_forged_mturk_submit_target_is_refused_with_an_escaped_reason(
    client: Any, make_study: Callable[..., SeededStudy]
) -> None:
    seeded = make_study()
    response = client.get(
        f"/s/{seeded.slug}",
        params={"workerId": "W1", "assignmentId": "A1", "turkSubmitTo": "https://x.io/<b>"},
    )
    assert response.status_code == 400
    assert "This study link is not valid" in response.text
    assert "turkSubmitTo is &#39;https://x.io/&lt;b&gt;&#39;" in response.text
    assert "<b>" not in response.text


def test_a_worker_who_completed_gets_a_clear_page(
    client: Any, make_study: Callable[..., SeededStudy], committed: sessionmaker[Session]
) -> None:
    seeded = make_study()
    with session_scope(committed) as session:
        session.add(
            Participant(
                study_id=seeded.study_id,
                dataset_id=seeded.dataset_id,
                platform="prolific",
                worker_id="P-DONE",
                status="completed",
            )
        )
    response = client.get(f"/s/{seeded.slug}", params={"PROLIFIC_PID": "P-DONE"})
    assert response.status_code == 200
    assert "You have already completed this study" in response.text
    assert "study-config" not in response.text
    # Another worker still gets the journey.
    other = client.get(f"/s/{seeded.slug}", params={"PROLIFIC_PID": "P-NEW"})
    assert "study-config" in other.text
    assert _participants(committed, seeded.study_id) == 1


def test_completed_page_for_direct_participants(
    client: Any, make_study: Callable[..., SeededStudy]
) -> None:
    seeded = make_study()
    response = client.get(f"/s/{seeded.slug}/completed")
    assert response.status_code == 200
    assert "This study cannot start for you" in response.text
    assert "Each person takes this study once" in response.text


def test_completed_page_tells_only_the_study_state_never_the_worker_state(
    client: Any, make_study: Callable[..., SeededStudy], committed: sessionmaker[Session]
) -> None:
    # Public and without a credential: the page must not tell whether a worker completed
    # (QA 16); it says whether the study is open, and one neutral text otherwise.
    open_study = make_study()
    with session_scope(committed) as session:
        session.add(
            Participant(
                study_id=open_study.study_id,
                dataset_id=open_study.dataset_id,
                platform="direct",
                worker_id="direct-abc",
                status="completed",
            )
        )
    done = client.get(
        f"/s/{open_study.slug}/completed", params={"platform": "direct", "worker_id": "direct-abc"}
    )
    unknown = client.get(
        f"/s/{open_study.slug}/completed", params={"platform": "direct", "worker_id": "direct-new"}
    )
    assert done.status_code == unknown.status_code == 200
    assert done.text == unknown.text
    assert "You have already completed this study" not in done.text
    closed = make_study(status="closed")
    refused = client.get(
        f"/s/{closed.slug}/completed", params={"platform": "direct", "worker_id": "direct-new"}
    )
    assert refused.status_code == 403
    assert "not taking participants" in refused.text


@pytest.mark.parametrize("status", ["draft", "closed"])
def test_a_study_that_is_not_open_says_so(
    client: Any, make_study: Callable[..., SeededStudy], status: str
) -> None:
    seeded = make_study(status=status)
    for params in ({}, {"PROLIFIC_PID": "P1"}):
        response = client.get(f"/s/{seeded.slug}", params=params)
        assert response.status_code == 403
        assert "not taking participants" in response.text
        assert "study-config" not in response.text


def test_a_paused_study_lets_sessions_in_progress_resume_but_takes_no_one_new(
    client: Any, make_study: Callable[..., SeededStudy], committed: sessionmaker[Session]
) -> None:
    seeded = make_study(status="paused")
    with session_scope(committed) as session:
        session.add(
            Participant(
                study_id=seeded.study_id,
                dataset_id=seeded.dataset_id,
                platform="prolific",
                worker_id="P-GOING",
                status="in_progress",
            )
        )
    going = client.get(f"/s/{seeded.slug}", params={"PROLIFIC_PID": "P-GOING"})
    assert going.status_code == 200
    assert _page_config(going.text)["can_start"] is True
    new = client.get(f"/s/{seeded.slug}", params={"PROLIFIC_PID": "P-NEW"})
    assert new.status_code == 403
    assert "not taking participants" in new.text
    # A direct visitor may hold a session in this browser: study.js decides, told it cannot
    # start a new one.
    direct = client.get(f"/s/{seeded.slug}")
    assert direct.status_code == 200
    assert _page_config(direct.text)["can_start"] is False
    assert _participants(committed, seeded.study_id) == 1


def test_unknown_study_is_a_404_page_with_the_slug_escaped(client: Any) -> None:
    response = client.get("/s/%3Cscript%3Eno")
    assert response.status_code == 404
    assert "Study not found" in response.text
    assert "&lt;script&gt;no" in response.text
    assert "<script>no" not in response.text
    assert client.get("/s/nope/completed").status_code == 404


def test_static_assets_are_served_and_confined(client: Any) -> None:
    for path, kind in (
        ("/static/js/player.js", "javascript"),
        ("/static/js/study.js", "javascript"),
        ("/static/css/participant.css", "text/css"),
    ):
        response = client.get(path)
        assert response.status_code == 200, path
        assert kind in response.headers["content-type"]
    assert client.get("/static/../service/config.py").status_code == 404
    assert client.get("/static/%2e%2e/pyproject.toml").status_code == 404


def test_study_js_never_writes_html_from_data() -> None:
    from service.web.templating import STATIC_DIR

    for name in ("study.js", "player.js"):
        source = (STATIC_DIR / "js" / name).read_text()
        for sink in ("innerHTML", "outerHTML", "insertAdjacentHTML", "document.write", "eval("):
            assert sink not in source, f"{name} uses {sink}"
