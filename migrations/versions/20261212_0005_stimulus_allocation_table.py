"""The allocation counters move out of ``stimulus`` into a narrow table of their own.

An update rewrites the whole row, and a stimulus row carries its frames: on SQLite about 29
overflow pages per gait, which every sign-up rewrote for each of its 6-12 gaits (0.6 ms and
about 1.4 MB of WAL per sign-up, and a checkpoint every few sign-ups). The counters are copied
into ``stimulus_allocation`` (with the stimulus' study and dataset, for a covering index), then
``stimulus.n_allocated``, its check constraint and revision 0004's covering index are dropped.

On SQLite dropping the column rebuilds ``stimulus`` (Alembic's batch mode: copy, drop, rename);
``migrations/env.py`` runs migrations with foreign keys off, as SQLite's procedure requires,
because dropping a referenced table with them on would first delete (or cascade to) its
children. This revision refuses to run otherwise.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-12 19:00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0005'
down_revision: str | Sequence[str] | None = '0004'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _require_foreign_keys_off() -> None:
    bind = op.get_bind()
    if bind.dialect.name == "sqlite" and bind.exec_driver_sql("PRAGMA foreign_keys").scalar():
        raise RuntimeError(
            "revision 0005 rebuilds the stimulus table and needs SQLite's foreign keys off "
            "(migrations/env.py turns them off); with them on, the rebuild would delete the "
            "trials, labels and features that reference stimuli"
        )


def upgrade() -> None:
    op.create_table('stimulus_allocation',
    sa.Column('stimulus_id', sa.Integer(), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=False),
    sa.Column('dataset_id', sa.Integer(), nullable=False),
    sa.Column('n_allocated', sa.Integer(), nullable=False),
    sa.CheckConstraint('n_allocated >= 0', name=op.f('ck_stimulus_allocation_n_allocated_nonnegative')),
    sa.ForeignKeyConstraint(['stimulus_id'], ['stimulus.id'], name=op.f('fk_stimulus_allocation_stimulus_id_stimulus'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('stimulus_id', name=op.f('pk_stimulus_allocation'))
    )
    op.create_index(
        'ix_stimulus_allocation_study_id_counts', 'stimulus_allocation',
        ['study_id', 'stimulus_id', 'dataset_id', 'n_allocated'], unique=False,
    )
    op.execute(
        "INSERT INTO stimulus_allocation (stimulus_id, study_id, dataset_id, n_allocated) "
        "SELECT id, study_id, dataset_id, n_allocated FROM stimulus"
    )
    _require_foreign_keys_off()
    op.drop_index('ix_stimulus_allocation', table_name='stimulus')
    with op.batch_alter_table('stimulus', schema=None) as batch_op:
        batch_op.drop_constraint(op.f('ck_stimulus_n_allocated_nonnegative'), type_='check')
        batch_op.drop_column('n_allocated')


def downgrade() -> None:
    _require_foreign_keys_off()
    with op.batch_alter_table('stimulus', schema=None) as batch_op:
        batch_op.add_column(sa.Column('n_allocated', sa.Integer(), nullable=False,
                                      server_default='0'))
    op.execute(
        "UPDATE stimulus SET n_allocated = (SELECT a.n_allocated FROM stimulus_allocation a "
        "WHERE a.stimulus_id = stimulus.id) "
        "WHERE id IN (SELECT stimulus_id FROM stimulus_allocation)"
    )
    with op.batch_alter_table('stimulus', schema=None) as batch_op:
        batch_op.alter_column('n_allocated', server_default=None)
        batch_op.create_check_constraint(
            op.f('ck_stimulus_n_allocated_nonnegative'), 'n_allocated >= 0'
        )
    op.create_index(
        'ix_stimulus_allocation', 'stimulus', ['study_id', 'id', 'dataset_id', 'n_allocated'],
        unique=False,
    )
    op.drop_index('ix_stimulus_allocation_study_id_counts', table_name='stimulus_allocation')
    op.drop_table('stimulus_allocation')
