"""Queries for researcher accounts, API tokens and the admin landing page's study overview."""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import ColumnElement, case, func, select
from sqlalchemy.orm import Session

from service.db.models.auth import ApiToken, User
from service.db.models.study import Participant, ParticipantStatus, Study

__all__ = [
    "StudyProgress",
    "count_users",
    "get_token_by_hash",
    "get_user",
    "get_user_by_email",
    "study_progress",
]


def count_users(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(User)) or 0)


def get_user(session: Session, user_id: int) -> User | None:
    return session.get(User, user_id)


def get_user_by_email(session: Session, email: str) -> User | None:
    return session.scalar(select(User).where(User.email == email))


def get_token_by_hash(session: Session, token_hash: str) -> ApiToken | None:
    return session.scalar(select(ApiToken).where(ApiToken.token_hash == token_hash))


@dataclass(frozen=True)
class StudyProgress:
    slug: str
    title: str
    status: str
    in_progress: int
    completed: int
    abandoned: int


def study_progress(session: Session) -> list[StudyProgress]:
    """Every study with its participants counted by status, newest study first (one query)."""

    def count_status(status: ParticipantStatus) -> ColumnElement[int]:
        return func.coalesce(func.sum(case((Participant.status == status.value, 1), else_=0)), 0)

    rows = session.execute(
        select(
            Study.slug,
            Study.title,
            Study.status,
            count_status(ParticipantStatus.IN_PROGRESS),
            count_status(ParticipantStatus.COMPLETED),
            count_status(ParticipantStatus.ABANDONED),
        )
        .outerjoin(Participant, Participant.study_id == Study.id)
        .group_by(Study.id, Study.slug, Study.title, Study.status, Study.created_at)
        .order_by(Study.created_at.desc(), Study.id.desc())
    ).all()
    return [
        StudyProgress(slug, title, status, int(a), int(b), int(c))
        for slug, title, status, a, b, c in rows
    ]
