"""The researcher CSV exports over HTTP: guarded, streamed, exactly the stored answers."""

from __future__ import annotations

import csv
import io
import secrets
from typing import Any

import numpy as np
import pytest

from service.accounts import create_user, issue_token
from service.core.gait.features import FEATURE_NAMES
from service.core.gait.synth import random_walker_params, synthesize_walk
from service.db.engine import session_scope
from service.studies.setup import add_gaits, create_study

FORMULA_WORKER = "=HYPERLINK(\"http://x\")"


def _bearer(client: Any) -> dict[str, str]:
    email = f"exports-{secrets.token_hex(4)}@example.org"
    with session_scope(client.app.state.sessionmaker) as session:
        create_user(session, email, "a long enough password")
        token = issue_token(session, email).token
    return {"Authorization": f"Bearer {token}"}


def _study(client: Any, slug: str, n_gaits: int = 6, subset: int = 3) -> None:
    rng = np.random.default_rng(7)
    gaits = [(f"g{i}", synthesize_walk(random_walker_params(rng), n_frames=60, seed=i))
             for i in range(n_gaits)]
    with session_scope(client.app.state.sessionmaker) as session:
        create_study(session, slug=slug, title="Export test", status="open")
        add_gaits(session, slug, "CMU", gaits, subset_size=subset)


def _take(client: Any, slug: str, worker: str, rating: int) -> int:
    """One participant through the participant API; returns the answers stored."""
    created = client.post(f"/api/v1/studies/{slug}/sessions",
                          json={"platform": "prolific", "worker_id": worker})
    assert created.status_code == 201, created.text
    body = created.json()
    for trial in body["trials"]:
        ratings = {item["name"]: rating for item in trial["items"]}
        answer = client.post(
            f"/api/v1/sessions/{body['token']}/trials/{trial['id']}/response",
            json={"ratings": ratings, "watched_ms": 2500},
        )
        assert answer.status_code == 201, answer.text
    assert client.post(f"/api/v1/sessions/{body['token']}/complete").status_code == 200
    return len(body["trials"])


def _csv(response: Any) -> list[dict[str, str]]:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/csv")
    return list(csv.DictReader(io.StringIO(response.text)))


def test_exports_need_credentials(client: Any, unique_slug: Any) -> None:
    slug = unique_slug("exports")
    _study(client, slug)
    for kind in ("labels", "responses", "participants", "features"):
        response = client.get(f"/api/v1/studies/{slug}/export/{kind}.csv")
        assert response.status_code == 401


def test_responses_and_participants_exports(client: Any, unique_slug: Any) -> None:
    slug = unique_slug("exports")
    _study(client, slug)
    headers = _bearer(client)
    stored = _take(client, slug, "worker-a", 4) + _take(client, slug, FORMULA_WORKER, 2)

    responses = _csv(client.get(f"/api/v1/studies/{slug}/export/responses.csv", headers=headers))
    assert len(responses) == stored * 4  # the long form: one row per item of each answer
    assert list(responses[0])[:5] == ["participant_id", "gait_id", "dataset", "item", "rating"]
    # One row per (trial, item): nothing stored twice.
    assert len({(r["trial_id"], r["item"]) for r in responses}) == len(responses)
    workers = {r["worker_id"] for r in responses}
    assert workers == {"worker-a", "'" + FORMULA_WORKER}  # the formula is neutralised
    by_worker = {w: {r["rating"] for r in responses if r["worker_id"] == w
                     and r["is_attention_check"] == "false"} for w in workers}
    assert by_worker == {"worker-a": {"4"}, "'" + FORMULA_WORKER: {"2"}}

    participants = _csv(
        client.get(f"/api/v1/studies/{slug}/export/participants.csv", headers=headers)
    )
    assert [p["status"] for p in participants] == ["completed", "completed"]
    assert sum(int(p["n_answered"]) for p in participants) == stored
    assert "attachment" in client.get(
        f"/api/v1/studies/{slug}/export/participants.csv", headers=headers
    ).headers["content-disposition"]


def test_features_export_has_every_stimulus(client: Any, unique_slug: Any) -> None:
    slug = unique_slug("exports")
    _study(client, slug, n_gaits=4)
    rows = _csv(client.get(f"/api/v1/studies/{slug}/export/features.csv",
                           headers=_bearer(client)))
    assert [r["gait_id"] for r in rows] == ["g0", "g1", "g2", "g3"]
    assert list(rows[0]) == ["gait_id", "dataset", *FEATURE_NAMES]


def test_labels_before_any_answer_is_a_clean_404(client: Any, unique_slug: Any) -> None:
    slug = unique_slug("exports")
    _study(client, slug)
    response = client.get(f"/api/v1/studies/{slug}/export/labels.csv", headers=_bearer(client))
    assert response.status_code == 404
    assert response.json()["detail"].startswith("no labels yet")


@pytest.mark.parametrize("kind", ["responses", "labels", "participants", "features"])
def test_unknown_study_is_404(client: Any, kind: str) -> None:
    response = client.get(f"/api/v1/studies/no-such-study-{secrets.token_hex(3)}/export/"
                          f"{kind}.csv", headers=_bearer(client))
    assert response.status_code == 404
    assert "no-such-study" in response.json()["detail"]


def test_unknown_kind_is_refused(client: Any, unique_slug: Any) -> None:
    response = client.get("/api/v1/studies/demo/export/passwords.csv", headers=_bearer(client))
    assert response.status_code in (404, 422)
