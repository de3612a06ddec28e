"""Every app process serves the newly active model without a restart."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.db.engine import session_scope
from service.db.repositories import models as model_rows
from service.errors import NotFound
from service.modeling.serving import ActiveModelCache
from service.web.app import create_app
from tests.integration.ml_support import gait_body, store_trained_model


def _client(url: str, folder: Path, refresh_s: float) -> TestClient:
    return TestClient(
        create_app(
            Settings(
                database_url=url,
                embedded_worker=False,
                data_dir=folder,
                model_refresh_s=refresh_s,
            )
        )
    )


def test_two_app_instances_follow_each_activation(
    migrated_url: str, factory: sessionmaker[Session], tmp_path: Path
) -> None:
    first_id = store_trained_model(factory, seed=1)
    body = gait_body(seed=9)
    with (
        _client(migrated_url, tmp_path / "a", 0) as a,
        _client(migrated_url, tmp_path / "b", 0) as b,
    ):
        assert a.post("/classify", json=body).json()["model"]["id"] == first_id
        assert b.post("/classify", json=body).json()["model"]["id"] == first_id
        second_id = store_trained_model(factory, seed=2)  # a new training, elsewhere
        assert second_id != first_id
        assert a.post("/classify", json=body).json()["model"]["id"] == second_id
        assert b.post("/classify", json=body).json()["model"]["id"] == second_id
        # Switching back (re-activating an older version) is followed as well.
        with session_scope(factory) as session:
            model_rows.activate_model_version(session, first_id)
        assert a.post("/api/v1/classify", json=body).json()["model"]["id"] == first_id
        assert b.post("/api/v1/classify", json=body).json()["model"]["id"] == first_id


def test_cache_checks_the_pointer_at_most_every_interval(factory: sessionmaker[Session]) -> None:
    first_id = store_trained_model(factory, seed=3)
    cache = ActiveModelCache(factory, refresh_s=3600)
    assert cache.get().version_id == first_id
    store_trained_model(factory, seed=4)
    assert cache.get().version_id == first_id  # within the interval: no query, same model
    fresh = ActiveModelCache(factory, refresh_s=0)
    assert fresh.get().version_id != first_id


def test_activation_refuses_an_unknown_version(factory: sessionmaker[Session]) -> None:
    with session_scope(factory) as session, pytest.raises(NotFound, match="model version -5"):
        model_rows.activate_model_version(session, -5)
    with pytest.raises(ValueError, match="refresh_s is -1"):
        ActiveModelCache(factory, refresh_s=-1)


def test_damaged_artifact_is_refused_with_503(
    migrated_url: str, factory: sessionmaker[Session], tmp_path: Path
) -> None:
    version_id = store_trained_model(factory, seed=5)
    with session_scope(factory) as session:
        version = model_rows.get_model_version(session, version_id)
        version.artifact = version.artifact[:-10]
    with _client(migrated_url, tmp_path, 0) as client:
        response = client.post("/classify", json=gait_body())
    assert response.status_code == 503
    assert f"model version {version_id} is damaged" in response.json()["detail"]
    store_trained_model(factory, seed=6)  # leave a sound model active for later tests


def test_artifact_from_another_scikit_learn_answers_503(
    migrated_url: str, factory: sessionmaker[Session], tmp_path: Path
) -> None:
    import hashlib

    import sklearn

    version_id = store_trained_model(factory, seed=7)
    with session_scope(factory) as session:
        version = model_rows.get_model_version(session, version_id)
        current = f'"sklearn_version": "{sklearn.__version__}"'.encode()
        older = f'"sklearn_version": "{"0" * len(sklearn.__version__.split(".")[0])}'
        older += sklearn.__version__[len(sklearn.__version__.split(".")[0]) :] + '"'
        assert current in version.artifact and len(older) == len(current)
        version.artifact = version.artifact.replace(current, older.encode(), 1)
        version.artifact_sha256 = hashlib.sha256(version.artifact).hexdigest()
    with _client(migrated_url, tmp_path, 0) as client:
        response = client.post("/classify", json=gait_body())
    assert response.status_code == 503
    assert f"model version {version_id} cannot be served" in response.json()["detail"]
    assert "retrain the model" in response.json()["detail"]
    store_trained_model(factory, seed=8)  # leave a sound model active for later tests
