"""The application shell on both databases: lifespan, health, migrations in place."""

from __future__ import annotations

from typing import Any

from sqlalchemy import inspect
from sqlalchemy.orm import Session, sessionmaker

from service.web.deps import DbSession  # module level: FastAPI resolves annotations here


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


def test_get_db_commits_on_success_and_rolls_back_on_error(
    app: Any, unique_slug: Any
) -> None:
    from fastapi.testclient import TestClient
    from sqlalchemy import select

    from service.db.models.study import Study
    from service.errors import Conflict
    from service.studies.setup import create_study
    kept, dropped = unique_slug("kept"), unique_slug("dropped")

    @app.post("/_test/create/{slug}")
    def create(slug: str, db: DbSession, fail: bool = False) -> dict[str, str]:
        create_study(db, slug=slug, title=slug)
        if fail:
            raise Conflict(f"refusing {slug} after writing it")
        return {"created": slug}

    with TestClient(app) as client:
        assert client.post(f"/_test/create/{kept}").status_code == 200
        failed = client.post(f"/_test/create/{dropped}", params={"fail": True})
        assert failed.status_code == 409
        assert failed.json() == {"detail": f"refusing {dropped} after writing it"}
        with client.app.state.sessionmaker() as session:
            slugs = set(session.scalars(select(Study.slug).where(Study.slug.in_([kept, dropped]))))
    assert slugs == {kept}


def test_openapi_documents_the_participant_api(client: Any) -> None:
    schema = client.get("/openapi.json").json()
    paths = schema["paths"]
    assert "/api/v1/studies/{slug}/sessions" in paths
    assert "/api/v1/sessions/{token}/trials/{trial_id}/response" in paths
    assert "/api/v1/sessions/{token}/complete" in paths
    assert "/api/v1/stimuli/{stimulus_id}.json" in paths
    assert client.get("/docs").status_code == 200


def test_create_app_builds_nothing_at_import_or_creation(tmp_path: Any) -> None:
    from service.config import Settings
    from service.web.app import create_app

    app = create_app(Settings(database_url=f"sqlite:///{tmp_path}/never.db", data_dir=tmp_path,
                              embedded_worker=False))
    assert not hasattr(app.state, "engine")
    assert not (tmp_path / "never.db").exists()
