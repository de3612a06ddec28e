"""The application shell on both databases: lifespan, health, migrations in place."""

from __future__ import annotations

from typing import Any

from sqlalchemy import inspect
from sqlalchemy.orm import Session, sessionmaker


def test_healthz_answers_after_a_database_round_trip(client: Any) -> None:
    response = client.get("/healthz")
    assert response.status_code == 200
    assert response.json() == {"status": "ok"}


def test_app_state_holds_engine_sessionmaker_and_settings(client: Any, migrated_url: str) -> None:
    state = client.app.state
    assert state.settings.database_url == migrated_url
    assert str(state.engine.url.render_as_string(hide_password=False)) == migrated_url
    with state.sessionmaker() as session:
        assert isinstance(session, Session)


def test_migrated_database_has_the_study_tables(sessionmaker_: sessionmaker[Session]) -> None:
    with sessionmaker_() as session:
        names = set(inspect(session.connection()).get_table_names())
    assert {"study", "dataset", "stimulus", "participant", "trial", "answer"} <= names
