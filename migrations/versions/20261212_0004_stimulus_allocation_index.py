"""A covering index for the allocation counters read by every sign-up (engineer P).

``SELECT dataset_id, id, n_allocated FROM stimulus WHERE study_id = ?`` is then answered from
the index alone: on SQLite the table rows carry the frames blob in overflow pages, which the
read otherwise walks to reach ``n_allocated`` (34 ms per sign-up for the demo's 179 gaits).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-12 15:05:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = '0004'
down_revision: str | Sequence[str] | None = '0003'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_index(
        'ix_stimulus_allocation', 'stimulus', ['study_id', 'id', 'dataset_id', 'n_allocated'],
        unique=False,
    )


def downgrade() -> None:
    op.drop_index('ix_stimulus_allocation', table_name='stimulus')
