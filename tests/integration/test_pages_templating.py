"""Every participant template autoescapes researcher- and participant-supplied text.

Each participant template under templates/ is rendered with a hostile payload in every piece of
text it shows; the raw markup must never come out, its escaped form must. A new participant
template without a context here fails ``test_every_participant_template_is_covered``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from service.core.study.design import DEFAULT_ITEMS
from service.web.participant_entry import Entry
from service.web.routes.pages import GENDER_OPTIONS, _page_config
from service.web.templating import TEMPLATES_DIR, get_templates

HOSTILE = '<script>alert("x")</script><img src=x onerror=alert(1)>'
ESCAPED = "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt;&lt;img src=x onerror=alert(1)&gt;"


def _hostile_study() -> SimpleNamespace:
    items = [item.to_json() for item in DEFAULT_ITEMS]
    items[0]["label"] = HOSTILE
    return SimpleNamespace(
        slug="demo",
        title=HOSTILE,
        description=HOSTILE,
        consent_text=HOSTILE,
        instructions_text=HOSTILE,
        items=items,
        status="open",
        datasets=[SimpleNamespace(subset_size=6)],
    )


def _contexts() -> dict[str, dict[str, Any]]:
    study = _hostile_study()
    entry = Entry(
        platform="prolific",
        worker_id=HOSTILE,
        platform_ids={"prolific_study_id": HOSTILE, "prolific_session_id": "s"},
    )
    return {
        "base.html": {},
        "participant/preview.html": {"study": study, "trials_hint": HOSTILE},
        "participant/message.html": {
            "heading": HOSTILE,
            "paragraphs": [HOSTILE],
            "study_title": HOSTILE,
        },
        "participant/study.html": {
            "study": study,
            "gender_options": GENDER_OPTIONS,
            "config": _page_config("demo", entry, study),
        },
    }


def _template_names() -> list[str]:
    return sorted(
        str(path.relative_to(TEMPLATES_DIR)) for path in TEMPLATES_DIR.rglob("*") if path.is_file()
    )


def _participant_template_names() -> list[str]:
    # The researcher pages (templates/admin/) have their own rendering tests; every template,
    # theirs included, gets the source check below and the environment's autoescaping.
    return [name for name in _template_names() if not name.startswith("admin/")]


def test_environment_autoescapes_every_file_name() -> None:
    env = get_templates().env
    # True, not select_autoescape's callable (which would skip .txt or extension-less files).
    assert env.autoescape is True


def test_every_participant_template_is_covered() -> None:
    assert _participant_template_names() == sorted(_contexts())


@pytest.mark.parametrize("name", _template_names())
def test_template_source_never_disables_escaping(name: str) -> None:
    source = (TEMPLATES_DIR / name).read_text()
    for marker in ("|safe", "| safe", "autoescape false", "Markup(", "{% raw"):
        assert marker not in source, f"{name} contains {marker!r}"


@pytest.mark.parametrize("name", sorted(_contexts()))
def test_hostile_text_comes_out_escaped(name: str) -> None:
    html = get_templates().get_template(name).render(_contexts()[name])
    assert "<script>alert" not in html
    assert "<img src=x" not in html
    if name != "base.html":
        assert ESCAPED in html or "\\u003cscript\\u003e" in html


def test_config_json_in_study_page_is_inert_and_round_trips() -> None:
    context = _contexts()["participant/study.html"]
    html = get_templates().get_template("participant/study.html").render(context)
    match = re.search(
        r'<script type="application/json" id="study-config">(.*?)</script>', html, re.S
    )
    assert match is not None
    embedded = match.group(1)
    # |tojson escapes <, >, & and ' so the payload cannot close the script element.
    assert "</script" not in embedded.lower()
    decoded = json.loads(embedded)
    assert decoded["worker_id"] == HOSTILE
    assert decoded["items"][0]["label"] == HOSTILE
    assert decoded["platform_ids"]["prolific_study_id"] == HOSTILE


def test_templates_live_in_the_project() -> None:
    assert (TEMPLATES_DIR / "participant" / "study.html").is_file()
    assert Path(TEMPLATES_DIR).name == "templates"
