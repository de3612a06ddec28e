"""The participants' in-progress index led by the status: one index only leads with the study.

The index on ``(study_id, status, last_active_at)`` becomes one on ``(status, study_id,
last_active_at)``: the same columns, the status first. It serves what it is for as before: a
study's sessions in progress, oldest first (the abandonment sweep and the sign-up's check for a
stale session, both with the status and the study fixed).

Why: the lane's PostgreSQL connections plan each statement once for all values (generic plans,
``service.db.awaiting``), maybe while the tables have no statistics yet. A sign-up probes
whether each worker already has a session by (study, platform, worker id), which is the unique
index's key; but with both indexes led by the study the two cost the same to the planner, and
it took this one, reading every participant of the study to filter them at every sign-up
(1,499 rows removed by the filter for one probe, at 1,500 participants). Led by the status,
this index cannot serve that probe; the unique index leads with the study and still serves every
lookup by study alone, and the cascade from ``study``.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-22 02:10:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = '0007'
down_revision: str | Sequence[str] | None = '0006'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.drop_index('ix_participant_study_id_status_last_active_at', table_name='participant')
    op.create_index('ix_participant_status_study_id_last_active_at', 'participant',
                    ['status', 'study_id', 'last_active_at'], unique=False)


def downgrade() -> None:
    op.drop_index('ix_participant_status_study_id_last_active_at', table_name='participant')
    op.create_index('ix_participant_study_id_status_last_active_at', 'participant',
                    ['study_id', 'status', 'last_active_at'], unique=False)
