"""Liveness with a database round trip."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text

from service.web.deps import DbSession

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz(db: DbSession) -> dict[str, str]:
    """200 ``{"status": "ok"}`` once the database answers a query."""
    db.execute(text("SELECT 1"))
    return {"status": "ok"}
