"""SQLite commits are synced to disk unless the deployment asks otherwise.

``synchronous=FULL`` (the default) makes a confirmed answer survive a power loss; ``NORMAL`` is
the documented, opt-in trade (``DEMEANOR_SQLITE_SYNCHRONOUS=normal``). These tests read the
pragma back from real connections: the engine's, the app's and the participant lane's own.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from service.config import Settings
from service.db.engine import make_engine
from service.db.migrate import migrate
from service.web.app import create_app

# SQLite's numbering of the pragma's values.
FULL, NORMAL = 2, 1


def _pragmas(engine) -> tuple[int, str]:  # type: ignore[no-untyped-def]
    with engine.connect() as connection:
        synchronous = connection.exec_driver_sql("PRAGMA synchronous").scalar_one()
        journal = connection.exec_driver_sql("PRAGMA journal_mode").scalar_one()
    return int(synchronous), str(journal)


def test_an_engine_syncs_every_commit_by_default_and_normal_only_when_asked(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'durable.db'}"
    for kwargs, expected in (({}, FULL), ({"sqlite_synchronous": "full"}, FULL),
                             ({"sqlite_synchronous": "normal"}, NORMAL)):
        engine = make_engine(url, **kwargs)
        try:
            assert _pragmas(engine) == (expected, "wal"), kwargs
        finally:
            engine.dispose()


def test_an_unknown_synchronous_value_is_refused_with_the_allowed_ones(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"sqlite_synchronous is 'off'; allowed: full, normal"):
        make_engine(f"sqlite:///{tmp_path / 'x.db'}", sqlite_synchronous="off")
    with pytest.raises(ValidationError, match="sqlite_synchronous"):
        Settings(sqlite_synchronous="off")  # type: ignore[arg-type]


def test_the_setting_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    assert Settings().sqlite_synchronous == "full"
    monkeypatch.setenv("DEMEANOR_SQLITE_SYNCHRONOUS", "normal")
    assert Settings().sqlite_synchronous == "normal"


@pytest.mark.parametrize("choice, expected", [("full", FULL), ("normal", NORMAL)])
def test_the_app_and_its_participant_lane_use_the_configured_value(
    tmp_path: Path, choice: str, expected: int
) -> None:
    url = f"sqlite:///{tmp_path / 'app.db'}"
    migrate(url)
    settings = Settings(database_url=url, embedded_worker=False, data_dir=tmp_path,
                        warm_stimuli=False, sqlite_synchronous=choice)  # type: ignore[arg-type]
    app = create_app(settings)
    with TestClient(app):
        assert _pragmas(app.state.engine)[0] == expected
        lane = app.state.participant_lane
        connection = lane._take()
        try:
            assert connection.exec_driver_sql("PRAGMA synchronous").scalar_one() == expected
        finally:
            lane._give(connection)
