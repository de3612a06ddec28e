"""The allocation counters updated in place on PostgreSQL; one redundant trial index dropped.

``stimulus_allocation``: revision 0005's covering index (``study_id, stimulus_id, dataset_id,
n_allocated``) gives way to one on ``study_id``. With the counter in an index, PostgreSQL could
not update it as a heap-only tuple: every one of a sign-up's 6-12 raises added an entry to both
of the table's indexes, and the dead entries piled up in the study's range of the covering
index until a vacuum (1,529 for 179 live rows after 150 sign-ups), all of them walked by every
sign-up's read of the counters. The table's fillfactor is set to 50 and the table rewritten
(``CLUSTER``, a table of one narrow row per stimulus) so that its pages have room for the new
versions. Measured under the crowd (``benchmarks/study_load.py``, PostgreSQL, C=32, interleaved
with the code before): 70-71 -> 86-88 participants/s, the sign-up's p50 145 -> 104 ms; the dead
entries grow with the sign-ups between two vacuums, so a short run in process shows less. On
SQLite the rows are narrow now (revision 0005), and the counters' read through the new index
cost nothing measurable.

``trial``: ``ix_trial_participant_id`` goes; the unique ``(participant_id, position)`` leads with
the same column and serves every lookup (and the cascade from ``participant``) it served, so it
was one more index entry written per trial for nothing.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-21 17:15:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = '0006'
down_revision: str | Sequence[str] | None = '0005'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _on_postgresql() -> bool:
    return op.get_bind().dialect.name == "postgresql"


def upgrade() -> None:
    op.drop_index('ix_stimulus_allocation_study_id_counts', table_name='stimulus_allocation')
    op.create_index(
        'ix_stimulus_allocation_study_id', 'stimulus_allocation', ['study_id'], unique=False
    )
    if _on_postgresql():
        op.execute("ALTER TABLE stimulus_allocation SET (fillfactor = 50)")
        # The setting applies to pages written from now on; the rewrite applies it to the rows
        # already there (allowed in a transaction for one named table).
        op.execute("CLUSTER stimulus_allocation USING pk_stimulus_allocation")
    op.drop_index('ix_trial_participant_id', table_name='trial')


def downgrade() -> None:
    op.create_index('ix_trial_participant_id', 'trial', ['participant_id'], unique=False)
    if _on_postgresql():
        op.execute("ALTER TABLE stimulus_allocation RESET (fillfactor)")
    op.drop_index('ix_stimulus_allocation_study_id', table_name='stimulus_allocation')
    op.create_index(
        'ix_stimulus_allocation_study_id_counts', 'stimulus_allocation',
        ['study_id', 'stimulus_id', 'dataset_id', 'n_allocated'], unique=False,
    )
