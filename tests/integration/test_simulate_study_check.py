"""QA item 11: ``demeanor simulate`` asks the server for the study before any participant
starts, and a study it cannot take (unknown, draft, paused, closed) or a server it cannot reach
is one line and exit 2, with nobody signed up."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from service.cli import main
from service.config import Settings
from service.db.engine import session_scope
from service.db.models.study import Participant, Study, StudyStatus
from service.web.app import create_app
from tests.integration.ml_support import free_port, live_server, seed_small_study


@pytest.fixture
def studies(factory: sessionmaker[Session], unique_slug: Any) -> dict[str, str]:
    """One small study (four gaits) per status."""
    slugs = {}
    for status in StudyStatus:
        slug = unique_slug(f"sim-{status.value}")
        seed_small_study(factory, slug, datasets=(("CMU", 4, 2),), n_frames=30)
        with session_scope(factory) as session:
            study = session.scalars(select(Study).where(Study.slug == slug)).one()
            study.status = status.value
        slugs[status.value] = slug
    return slugs


@pytest.fixture
def url(migrated_url: str, tmp_path: Path) -> Iterator[str]:
    settings = Settings(database_url=migrated_url, embedded_worker=False, data_dir=tmp_path)
    with live_server(create_app(settings)) as base:
        yield base


def _participants(factory: sessionmaker[Session]) -> int:
    with session_scope(factory, write=False) as session:
        return int(session.scalar(select(func.count()).select_from(Participant)) or 0)


def _simulate(url: str, slug: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["simulate", "--url", url, "--study", slug, "--participants", "2",
                 "--concurrency", "2"])  # fmt: skip
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_an_unknown_study_is_one_line_with_the_servers_message(
    url: str, factory: sessionmaker[Session], capsys: pytest.CaptureFixture[str]
) -> None:
    before = _participants(factory)  # the database is shared by the whole test session
    code, out, err = _simulate(url, "nope", capsys)
    assert (code, out) == (2, "")
    assert err == "demeanor simulate: error: study 'nope': no study with slug 'nope'\n"
    assert _participants(factory) == before


def test_a_draft_study_is_not_shown_by_the_server(
    url: str, studies: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    slug = studies["draft"]
    code, out, err = _simulate(url, slug, capsys)
    assert (code, out) == (2, "")
    assert err == f"demeanor simulate: error: study {slug!r}: no study with slug {slug!r}\n"


@pytest.mark.parametrize("status", ["paused", "closed"])
def test_a_study_not_open_is_one_line_and_nobody_signs_up(
    url: str,
    studies: dict[str, str],
    factory: sessionmaker[Session],
    capsys: pytest.CaptureFixture[str],
    status: str,
) -> None:
    before = _participants(factory)
    slug = studies[status]
    code, out, err = _simulate(url, slug, capsys)
    assert (code, out) == (2, "")
    assert err == (
        f"demeanor simulate: error: study {slug!r} is {status} at {url}; it takes new "
        "participants only while open\n"
    )
    assert _participants(factory) == before


def test_an_open_study_is_taken(
    url: str, studies: dict[str, str], factory: sessionmaker[Session],
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    before = _participants(factory)
    code, out, err = _simulate(url, studies["open"], capsys)
    assert code == 0, err
    assert "failures: none" in out
    assert _participants(factory) == before + 2


def test_an_unreachable_server_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    base = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    code, out, err = _simulate(base, "demo", capsys)
    assert (code, out) == (2, "")
    assert err.startswith(f"demeanor simulate: error: cannot reach {base}: ")
    assert err.count("\n") == 1
