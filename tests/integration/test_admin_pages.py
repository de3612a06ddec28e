"""The /admin landing page and /api/v1/admin/studies: studies with participant progress."""

from __future__ import annotations

import re
import secrets
from typing import Any

import numpy as np

from service.accounts import create_user, issue_token
from service.core.gait.synth import random_walker_params, synthesize_walk
from service.db.engine import session_scope
from service.studies.setup import add_gaits, create_study

PASSWORD = "correct horse battery staple"
TITLE = "<script>alert('x')</script> & co"


def _study(client: Any, slug: str) -> None:
    rng = np.random.default_rng(2)
    gaits = [(f"g{i}", synthesize_walk(random_walker_params(rng), n_frames=40, seed=i))
             for i in range(4)]
    with session_scope(client.app.state.sessionmaker) as session:
        create_study(session, slug=slug, title=TITLE, status="open")
        add_gaits(session, slug, "CMU", gaits, subset_size=2)


def _participant(client: Any, slug: str, worker: str, *, finish: bool) -> None:
    body = client.post(f"/api/v1/studies/{slug}/sessions",
                       json={"platform": "direct", "worker_id": worker}).json()
    if not finish:
        return
    for trial in body["trials"]:
        ratings = {item["name"]: 3 for item in trial["items"]}
        client.post(f"/api/v1/sessions/{body['token']}/trials/{trial['id']}/response",
                    json={"ratings": ratings, "watched_ms": 2000})
    assert client.post(f"/api/v1/sessions/{body['token']}/complete").status_code == 200


def test_progress_is_counted_per_study(client: Any, unique_slug: Any) -> None:
    slug = unique_slug("progress")
    _study(client, slug)
    _participant(client, slug, "done-1", finish=True)
    _participant(client, slug, "done-2", finish=True)
    _participant(client, slug, "busy-1", finish=False)
    email = f"progress-{secrets.token_hex(4)}@example.org"
    with session_scope(client.app.state.sessionmaker) as session:
        create_user(session, email, PASSWORD)
        token = issue_token(session, email).token

    studies = client.get("/api/v1/admin/studies",
                         headers={"Authorization": f"Bearer {token}"}).json()
    mine = [s for s in studies if s["slug"] == slug]
    assert mine == [{"slug": slug, "title": TITLE, "status": "open",
                     "participants": {"in_progress": 1, "completed": 2, "abandoned": 0}}]

    page = client.get("/admin/login")
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', page.text)
    assert csrf
    client.post("/admin/login", data={"email": email, "password": PASSWORD,
                                      "csrf_token": csrf.group(1)})
    home = client.get("/admin")
    assert home.status_code == 200
    assert "<script>alert" not in home.text  # researcher text is escaped
    assert "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; &amp; co" in home.text
    row = re.search(rf"<code>{re.escape(slug)}</code></td>\s*<td>open</td>\s*<td>1</td>\s*"
                    r"<td>2</td>\s*<td>0</td>", home.text)
    assert row, "the study's row shows 1 in progress, 2 completed, 0 abandoned"
    assert f"/api/v1/studies/{slug}/export/responses.csv" in home.text
