"""The command line's shell: databases that cannot be used, closed pipes, missing commands.

Every failure here must be one line on stderr and exit status 2 (141 for a closed pipe), never a
traceback, and a command that only reads must not create an empty SQLite file.
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from service import cli
from service.cli import EXIT_BROKEN_PIPE, build_parser, main
from service.config import get_settings
from service.db.engine import make_engine, make_sessionmaker
from service.db.migrate import migrate
from service.db.schema_check import (
    DatabaseNotReady,
    explain_database_error,
    open_existing_database,
    shown_url,
)

REPO = Path(__file__).resolve().parents[2]
UNREACHABLE = "postgresql+psycopg://demeanor:s3cret@127.0.0.1:1/nowhere"


@pytest.fixture
def use_database(monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[[str], None]]:
    """``use_database(url)`` points DEMEANOR_DATABASE_URL (and the cached settings) at ``url``."""

    def point(url: str) -> None:
        monkeypatch.setenv("DEMEANOR_DATABASE_URL", url)
        get_settings.cache_clear()

    try:
        yield point
    finally:
        get_settings.cache_clear()


def _gait_file(tmp_path: Path) -> Path:
    import numpy as np

    from service.core.gait.synth import synthesize_walk

    path = tmp_path / "walk.npy"
    np.save(path, synthesize_walk(n_frames=40).frames)
    return path


def _reading_commands(tmp_path: Path) -> list[list[str]]:
    gait = str(_gait_file(tmp_path))
    return [
        ["analyze", "--study", "demo"],
        ["train", "--study", "demo"],
        ["export", "responses", "--study", "demo"],
        ["export", "labels", "--study", "demo", "-o", str(tmp_path / "labels.csv")],
        ["classify", gait, "--fps", "30"],
    ]


def _one_error_line(err: str, command: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"demeanor {command}: error: "), err
    assert "Traceback" not in err
    return lines[0]


# ---- a database that was never migrated (QA 6) ----


def test_a_missing_sqlite_file_is_reported_and_not_created(
    tmp_path: Path, use_database: Callable[[str], None], capsys: pytest.CaptureFixture[str]
) -> None:
    database = tmp_path / "nothing-here.db"
    use_database(f"sqlite:///{database}")
    for argv in _reading_commands(tmp_path):
        assert main(argv) == 2, argv
        out = capsys.readouterr()
        line = _one_error_line(out.err, argv[0])
        assert f"sqlite:///{database}" in line and "`demeanor serve`" in line, line
        assert out.out == ""  # export: not even the CSV header
        assert not database.exists(), argv
        assert not list(tmp_path.glob("nothing-here.db*")), argv
    assert not (tmp_path / "labels.csv").exists()


def test_an_unmigrated_database_is_reported_on_both_backends(
    fresh_database_url: str,
    tmp_path: Path,
    use_database: Callable[[str], None],
    capsys: pytest.CaptureFixture[str],
) -> None:
    if fresh_database_url.startswith("sqlite"):
        # An existing SQLite file holding something else (an empty file left by older versions
        # behaves the same).
        path = make_url(fresh_database_url).database
        assert path is not None
        with sqlite3.connect(path) as connection:
            connection.execute("CREATE TABLE unrelated (x INTEGER)")
        connection.close()
    use_database(fresh_database_url)
    for argv in _reading_commands(tmp_path):
        assert main(argv) == 2, argv
        out = capsys.readouterr()
        line = _one_error_line(out.err, argv[0])
        assert "has no Demeanor tables" in line and "`demeanor serve`" in line, line
        assert shown_url(fresh_database_url) in line
        assert out.out == ""


def test_a_database_at_an_older_revision_is_reported(
    fresh_database_url: str, use_database: Callable[[str], None], capsys: pytest.CaptureFixture[str]
) -> None:
    migrate(fresh_database_url, "0002")
    use_database(fresh_database_url)
    assert main(["export", "participants", "--study", "demo"]) == 2
    line = _one_error_line(capsys.readouterr().err, "export")
    assert "schema revision 0002" in line and "`demeanor serve`" in line, line


def test_open_existing_database_accepts_a_migrated_database(migrated_url: str) -> None:
    engine = open_existing_database(migrated_url)
    try:
        with engine.connect() as connection:
            assert connection.exec_driver_sql("SELECT count(*) FROM study").scalar() is not None
    finally:
        engine.dispose()


def test_open_existing_database_refuses_in_memory_sqlite() -> None:
    with pytest.raises(DatabaseNotReady, match="in-memory"):
        open_existing_database("sqlite://")


def test_export_of_an_unknown_study_writes_nothing(
    migrated_url: str,
    tmp_path: Path,
    use_database: Callable[[str], None],
    capsys: pytest.CaptureFixture[str],
) -> None:
    use_database(migrated_url)
    target = tmp_path / "out.csv"
    assert main(["export", "responses", "--study", "no-such-study-k"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and "no-such-study-k" in _one_error_line(out.err, "export")
    assert main(["export", "responses", "--study", "no-such-study-k", "-o", str(target)]) == 2
    capsys.readouterr()
    assert not target.exists() and list(tmp_path.iterdir()) == []


# ---- a bad DEMEANOR_DATABASE_URL, an unreachable server (QA 7) ----


@pytest.mark.parametrize(
    "url, expected",
    [
        ("not a url", "could not parse"),
        ("nosuchdialect://u:s3cret@host/db", "can't load plugin"),
        ("postgresql+psycopg2://u:s3cret@127.0.0.1/db", "needs the driver 'psycopg2'"),
        (UNREACHABLE, "connection"),
    ],
)
def test_an_unusable_url_is_one_line_with_the_password_hidden(
    url: str,
    expected: str,
    tmp_path: Path,
    use_database: Callable[[str], None],
    capsys: pytest.CaptureFixture[str],
) -> None:
    use_database(url)
    gait = str(_gait_file(tmp_path))
    commands = [
        *_reading_commands(tmp_path),
        # Commands that write or migrate go through the same shell.
        ["import", gait, "--fps", "30", "--dataset", "X", "--study", "k-study"],
    ]
    for argv in commands:
        assert main(argv) == 2, argv
        line = _one_error_line(capsys.readouterr().err, argv[0])
        assert expected in line.lower(), line
        assert "s3cret" not in line, line
        assert "DEMEANOR_DATABASE_URL" in line or "has no Demeanor tables" in line, line


def test_shown_url_hides_passwords_even_in_unparsable_urls() -> None:
    assert shown_url(UNREACHABLE) == "postgresql+psycopg://demeanor:***@127.0.0.1:1/nowhere"
    assert "s3cret" not in shown_url("post gres://u:s3cret@h/db")
    assert shown_url("sqlite:///x.db") == "sqlite:///x.db"


def test_explain_leaves_programming_errors_alone() -> None:
    assert explain_database_error(RuntimeError("no such table: x"), "sqlite://") is None
    assert explain_database_error(ModuleNotFoundError("x", name="numpyy"), "sqlite://") is None


# ---- a reader that closes the pipe early (QA 8) ----


def _run_into_closed_pipe(argv: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """Run ``demeanor argv`` with stdout a pipe whose reader has already gone."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before anything is written: every write fails
    try:
        return subprocess.run(
            [sys.executable, "-m", "service.cli", *argv],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            cwd=REPO,
            env=env,
            timeout=120,
            check=False,
        )
    finally:
        os.close(write_end)


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DEMEANOR_")}
    env.update(extra)
    return env


def test_features_into_a_closed_pipe_exits_quietly(shared_data: Path, tmp_path: Path) -> None:
    gait = shared_data / "cmu_bvh11"
    for fmt in ("csv", "json"):
        done = _run_into_closed_pipe(["features", "--format", fmt, str(gait)], _env())
        assert done.returncode == EXIT_BROKEN_PIPE, done.stderr
        assert done.stderr == "", done.stderr


@pytest.fixture
def real_factory(migrated_url: str) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated_url)
    try:
        yield make_sessionmaker(engine)
    finally:
        engine.dispose()


def test_export_into_a_closed_pipe_exits_quietly(
    migrated_url: str,
    real_factory: sessionmaker[Session],
    study_factory: Callable[..., str],
) -> None:
    slug = study_factory(real_factory, "pipe")
    done = _run_into_closed_pipe(
        ["export", "participants", "--study", slug], _env(DEMEANOR_DATABASE_URL=migrated_url)
    )
    assert done.returncode == EXIT_BROKEN_PIPE, done.stderr
    assert done.stderr == "", done.stderr


def test_features_into_head_has_no_traceback(shared_data: Path) -> None:
    # The shell's own pipeline, as the QA report ran it; whether the writer still had output
    # pending when head left depends on the pipe buffer, so 0 and 141 are both quiet endings.
    script = (
        f'"{sys.executable}" -m service.cli features --format csv "{shared_data / "cmu_iclone"}"'
        " | head -1 >/dev/null; echo ${PIPESTATUS[0]}"
    )
    done = subprocess.run(
        ["bash", "-c", script], capture_output=True, text=True, cwd=REPO, env=_env(),
        timeout=120, check=False,
    )  # fmt: skip
    assert done.stdout.strip() in ("0", str(EXIT_BROKEN_PIPE)), done.stderr
    assert "Traceback" not in done.stderr and "BrokenPipeError" not in done.stderr, done.stderr


# ---- every command module must load ----


def test_a_missing_command_module_is_a_hard_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "service.commands.no_such_command")
    )
    with pytest.raises(ModuleNotFoundError, match="no_such_command"):
        build_parser()


def test_every_listed_command_is_offered() -> None:
    parser = build_parser()
    subparsers = next(a for a in parser._actions if a.dest == "command")
    assert set(subparsers.choices) == {  # type: ignore[arg-type]
        "serve", "import", "features", "analyze", "train", "classify", "export", "simulate",
        "users",
    }  # fmt: skip


# ---- broken settings are named too ----


def test_an_invalid_setting_is_one_line_naming_the_variable(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("DEMEANOR_MAX_BODY_BYTES", "lots")
    monkeypatch.setenv("DEMEANOR_DATABASE_URL", f"sqlite:///{tmp_path / 'x.db'}")
    get_settings.cache_clear()
    try:
        for argv in (["export", "responses", "--study", "demo"], ["analyze", "--study", "demo"]):
            assert main(argv) == 2
            line = _one_error_line(capsys.readouterr().err, argv[0])
            assert "invalid setting DEMEANOR_MAX_BODY_BYTES: " in line, line
            assert "lots" not in line  # values are not echoed (they may be secrets)
    finally:
        get_settings.cache_clear()
    assert not (tmp_path / "x.db").exists()


def test_a_file_that_is_not_a_database_and_a_folder_are_named(
    tmp_path: Path, use_database: Callable[[str], None], capsys: pytest.CaptureFixture[str]
) -> None:
    garbage = tmp_path / "notes.db"
    garbage.write_text("these are not the tables you are looking for\n" * 100)
    use_database(f"sqlite:///{garbage}")
    assert main(["export", "responses", "--study", "demo"]) == 2
    line = _one_error_line(capsys.readouterr().err, "export")
    assert f"cannot use the database sqlite:///{garbage}" in line and "not a database" in line
    assert garbage.read_text().startswith("these are not")  # left untouched
    use_database(f"sqlite:///{tmp_path}")
    assert main(["train", "--study", "demo"]) == 2
    line = _one_error_line(capsys.readouterr().err, "train")
    assert "is a folder, not a SQLite file" in line, line
