"""Bring a database to the newest schema: ``migrate(url)`` is ``alembic upgrade head``."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

__all__ = ["REPO_ROOT", "alembic_config", "downgrade", "migrate"]

# The migrations folder sits beside the package (an editable install, as the README's command does).
REPO_ROOT = Path(__file__).resolve().parents[2]


def alembic_config(url: str) -> Config:
    """An Alembic config for ``url`` using the repository's alembic.ini and migrations/."""
    ini = REPO_ROOT / "alembic.ini"
    if not ini.is_file():
        raise FileNotFoundError(
            f"alembic.ini not found at {ini}; install the project from its source tree "
            "(pip install -e .) so the migrations are available"
        )
    config = Config(str(ini))
    config.set_main_option("script_location", str(REPO_ROOT / "migrations"))
    config.attributes["url"] = url
    return config


def migrate(url: str, revision: str = "head") -> None:
    """Upgrade the database at ``url`` to ``revision`` (default: the newest)."""
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    """Downgrade the database at ``url`` to ``revision`` (default: empty)."""
    command.downgrade(alembic_config(url), revision)
