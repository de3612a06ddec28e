"""Model versions and the single-row active-model pointer."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from service.db.base import utcnow
from service.db.models.ml import DEFAULT_SLOT, ActiveModel, ModelVersion
from service.errors import NotFound

__all__ = [
    "activate_model_version",
    "active_model_version",
    "active_model_version_id",
    "add_model_version",
    "get_model_version",
    "list_model_versions",
    "model_version_for_job",
]


def add_model_version(session: Session, **fields: Any) -> ModelVersion:
    """Insert a model version (see ``ModelVersion`` for the fields) and flush it."""
    version = ModelVersion(**fields)
    session.add(version)
    session.flush()
    return version


def get_model_version(session: Session, version_id: int) -> ModelVersion:
    version = session.get(ModelVersion, version_id)
    if version is None:
        raise NotFound(f"model version {version_id} does not exist")
    return version


def model_version_for_job(session: Session, job_id: int) -> ModelVersion | None:
    return session.scalars(select(ModelVersion).where(ModelVersion.job_id == job_id)).first()


def list_model_versions(session: Session) -> list[ModelVersion]:
    return list(session.scalars(select(ModelVersion).order_by(ModelVersion.id.desc())))


def activate_model_version(session: Session, version_id: int, *, slot: str = DEFAULT_SLOT) -> None:
    """Point ``slot`` at ``version_id`` in one statement (an upsert of the pointer row).

    One row per slot means exactly one active version, and the switch is atomic: a reader sees
    the old version or the new one, never none or two.
    """
    get_model_version(session, version_id)
    now = utcnow()
    dialect = session.get_bind().dialect.name
    insert = postgresql.insert if dialect == "postgresql" else sqlite.insert
    if dialect not in ("postgresql", "sqlite"):
        raise ValueError(f"database dialect {dialect!r}; expected 'postgresql' or 'sqlite'")
    statement = insert(ActiveModel).values(slot=slot, model_version_id=version_id, activated_at=now)
    session.execute(
        statement.on_conflict_do_update(
            index_elements=[ActiveModel.slot],
            set_={"model_version_id": version_id, "activated_at": now},
        )
    )
    session.flush()


def active_model_version_id(session: Session, *, slot: str = DEFAULT_SLOT) -> int | None:
    """The active version's id: one primary-key lookup, cheap enough for every request."""
    return session.scalar(select(ActiveModel.model_version_id).where(ActiveModel.slot == slot))


def active_model_version(session: Session, *, slot: str = DEFAULT_SLOT) -> ModelVersion | None:
    version_id = active_model_version_id(session, slot=slot)
    return None if version_id is None else session.get(ModelVersion, version_id)
