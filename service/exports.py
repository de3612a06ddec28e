"""What a study's data leaves as: one function per CSV export kind.

``EXPORTERS`` maps each kind to ``(session, slug) -> (columns, rows)`` with the rows produced
lazily, so a large study streams row by row. Both ``demeanor export`` and the researcher's
export routes use this table, so the two can never disagree.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from sqlalchemy.orm import Session

from service.db.repositories.exports import (
    PARTICIPANT_COLUMNS,
    RESPONSE_COLUMNS,
    iter_participant_rows,
    iter_response_rows,
)
from service.modeling.exports import feature_export, label_export

__all__ = ["EXPORTERS", "Exporter", "Rows"]

Rows = Iterable[Mapping[str, Any]]
Exporter = Callable[[Session, str], tuple[Sequence[str], Rows]]


def _responses(session: Session, slug: str) -> tuple[Sequence[str], Rows]:
    return RESPONSE_COLUMNS, iter_response_rows(session, slug)


def _participants(session: Session, slug: str) -> tuple[Sequence[str], Rows]:
    return PARTICIPANT_COLUMNS, iter_participant_rows(session, slug)


EXPORTERS: dict[str, Exporter] = {
    "responses": _responses,
    "participants": _participants,
    "labels": label_export,
    "features": feature_export,
}
