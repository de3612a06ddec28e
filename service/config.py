"""Settings from ``DEMEANOR_*`` environment variables and a ``.env`` file.

Nothing is built at import time: ``get_settings()`` reads the environment once, on first use, and
tests construct ``Settings(...)`` directly instead of editing the environment.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "get_settings"]


class Settings(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix="DEMEANOR_", env_file=".env", env_file_encoding="utf-8", extra="ignore"
    )

    database_url: str = Field(
        default_factory=lambda: f"sqlite:///{Path.cwd() / 'demeanor.db'}",
        description="SQLAlchemy URL; a SQLite file in the working directory by default, "
        "postgresql+psycopg://... to scale out",
    )
    secret_key: SecretStr | None = Field(
        default=None,
        description="Signs researcher session cookies; generated and kept in the data directory "
        "when unset",
    )
    sqlite_synchronous: Literal["full", "normal"] = Field(
        default="full",
        description="SQLite only: 'full' syncs every commit to disk, so a confirmed answer "
        "survives a power loss; 'normal' syncs at checkpoints only (faster; the last commits "
        "before a power loss or OS crash may be lost, never on an app crash)",
    )
    admin_email: str | None = None
    admin_password: SecretStr | None = None
    # Where SQLite-backed pieces (the huey queue file, generated secrets) live by default.
    data_dir: Path = Field(default_factory=Path.cwd)
    # huey backend: "sqlite" (embedded file, default), "redis" or "postgres"/"memory"
    queue_backend: str = "sqlite"
    redis_url: str = "redis://127.0.0.1:6379/0"
    # Largest accepted request body for gait uploads and /classify.
    max_body_bytes: int = 8 * 1024 * 1024
    # Largest accepted body for participant API calls (answers are tiny).
    max_participant_body_bytes: int = 16 * 1024
    # Run a queue consumer inside the app process (the single-machine default).
    embedded_worker: bool = True
    # How often (seconds) an app process checks which model version is active; 0 = every request.
    model_refresh_s: float = 1.0
    # Serve the common case of answers and cached stimuli in the participant lane
    # (service.web.participant_lane); false sends every request through the FastAPI routes.
    participant_lane: bool = True
    # Serve /classify's common case (a .npy or JSON body of a few hundred KB, the model cached)
    # in front of the middleware stack (service.web.classify_lane); false: the route serves all.
    classify_lane: bool = True
    # Build the stimulus cache of open studies in the background at start (service.studies).
    warm_stimuli: bool = True
    # Mount POST /api/v1/echo-size, the floor benchmarks/classify.py measures /classify against
    # (off in production: it reads any body up to max_body_bytes and does nothing with it).
    benchmark_routes: bool = False
    https_only_cookies: bool = False
    public_base_url: str | None = None


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
