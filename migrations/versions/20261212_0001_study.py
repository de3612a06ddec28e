"""Studies, datasets, stimuli, participants, trials and answers (engineer C).

Revision ID: 0001
Revises: 
Create Date: 2026-12-12 13:22:22.614053
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0001'
down_revision: str | Sequence[str] | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('study',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('slug', sa.String(length=64), nullable=False),
    sa.Column('title', sa.String(length=200), nullable=False),
    sa.Column('kind', sa.String(length=32), nullable=False),
    sa.Column('description', sa.Text(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('consent_text', sa.Text(), nullable=False),
    sa.Column('instructions_text', sa.Text(), nullable=False),
    sa.Column('items', sa.JSON(), nullable=False),
    sa.Column('attention_checks', sa.JSON(), nullable=False),
    sa.Column('abandon_after_s', sa.Integer(), nullable=False),
    sa.Column('completion_code', sa.String(length=64), nullable=False),
    sa.Column('prolific_completion_url', sa.String(length=500), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("status IN ('draft', 'open', 'paused', 'closed')", name=op.f('ck_study_status_allowed')),
    sa.CheckConstraint('abandon_after_s > 0', name=op.f('ck_study_abandon_after_positive')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_study')),
    sa.UniqueConstraint('slug', name=op.f('uq_study_slug'))
    )
    op.create_table('dataset',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=100), nullable=False),
    sa.Column('subset_size', sa.Integer(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint('subset_size >= 1', name=op.f('ck_dataset_subset_size_positive')),
    sa.ForeignKeyConstraint(['study_id'], ['study.id'], name=op.f('fk_dataset_study_id_study'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_dataset')),
    sa.UniqueConstraint('study_id', 'name', name=op.f('uq_dataset_study_id_name'))
    )
    with op.batch_alter_table('dataset', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_dataset_study_id'), ['study_id'], unique=False)

    op.create_table('participant',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=False),
    sa.Column('dataset_id', sa.Integer(), nullable=False),
    sa.Column('platform', sa.String(length=16), nullable=False),
    sa.Column('worker_id', sa.String(length=200), nullable=False),
    sa.Column('assignment_id', sa.String(length=200), nullable=True),
    sa.Column('hit_id', sa.String(length=200), nullable=True),
    sa.Column('turk_submit_to', sa.String(length=500), nullable=True),
    sa.Column('prolific_study_id', sa.String(length=200), nullable=True),
    sa.Column('prolific_session_id', sa.String(length=200), nullable=True),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('demographics', sa.JSON(), nullable=True),
    sa.Column('user_agent', sa.String(length=500), nullable=True),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('last_active_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('completed_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('abandoned_at', sa.DateTime(timezone=True), nullable=True),
    sa.CheckConstraint("platform IN ('mturk', 'prolific', 'direct')", name=op.f('ck_participant_platform_allowed')),
    sa.CheckConstraint("status IN ('in_progress', 'completed', 'abandoned')", name=op.f('ck_participant_status_allowed')),
    sa.ForeignKeyConstraint(['dataset_id'], ['dataset.id'], name=op.f('fk_participant_dataset_id_dataset'), ondelete='NO ACTION'),
    sa.ForeignKeyConstraint(['study_id'], ['study.id'], name=op.f('fk_participant_study_id_study'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_participant')),
    sa.UniqueConstraint('study_id', 'platform', 'worker_id', name=op.f('uq_participant_study_id_platform_worker_id'))
    )
    with op.batch_alter_table('participant', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_participant_dataset_id'), ['dataset_id'], unique=False)
        batch_op.create_index('ix_participant_study_id_status_last_active_at', ['study_id', 'status', 'last_active_at'], unique=False)

    op.create_table('session_token',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('token_hash', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['participant_id'], ['participant.id'], name=op.f('fk_session_token_participant_id_participant'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_session_token')),
    sa.UniqueConstraint('token_hash', name=op.f('uq_session_token_token_hash'))
    )
    with op.batch_alter_table('session_token', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_session_token_participant_id'), ['participant_id'], unique=False)

    op.create_table('stimulus',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=False),
    sa.Column('dataset_id', sa.Integer(), nullable=False),
    sa.Column('gait_id', sa.String(length=200), nullable=False),
    sa.Column('fps', sa.Float(), nullable=False),
    sa.Column('n_frames', sa.Integer(), nullable=False),
    sa.Column('frames', sa.LargeBinary(), nullable=False),
    sa.Column('source', sa.String(length=500), nullable=False),
    sa.Column('meta', sa.JSON(), nullable=False),
    sa.Column('n_allocated', sa.Integer(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint('fps > 0', name=op.f('ck_stimulus_fps_positive')),
    sa.CheckConstraint('n_allocated >= 0', name=op.f('ck_stimulus_n_allocated_nonnegative')),
    sa.ForeignKeyConstraint(['dataset_id'], ['dataset.id'], name=op.f('fk_stimulus_dataset_id_dataset'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['study_id'], ['study.id'], name=op.f('fk_stimulus_study_id_study'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_stimulus')),
    sa.UniqueConstraint('study_id', 'gait_id', name=op.f('uq_stimulus_study_id_gait_id'))
    )
    with op.batch_alter_table('stimulus', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_stimulus_dataset_id'), ['dataset_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_stimulus_study_id'), ['study_id'], unique=False)

    op.create_table('trial',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('position', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=32), nullable=False),
    sa.Column('stimulus_id', sa.Integer(), nullable=False),
    sa.Column('attention_instruction', sa.Text(), nullable=True),
    sa.Column('attention_expected', sa.JSON(), nullable=True),
    sa.CheckConstraint("kind IN ('rating', 'attention_check')", name=op.f('ck_trial_kind_allowed')),
    sa.ForeignKeyConstraint(['participant_id'], ['participant.id'], name=op.f('fk_trial_participant_id_participant'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['stimulus_id'], ['stimulus.id'], name=op.f('fk_trial_stimulus_id_stimulus'), ondelete='NO ACTION'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_trial')),
    sa.UniqueConstraint('participant_id', 'position', name=op.f('uq_trial_participant_id_position'))
    )
    with op.batch_alter_table('trial', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_trial_participant_id'), ['participant_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_trial_stimulus_id'), ['stimulus_id'], unique=False)

    op.create_table('answer',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('trial_id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('ratings', sa.JSON(), nullable=False),
    sa.Column('watched_ms', sa.Integer(), nullable=False),
    sa.Column('dropped_frames', sa.Integer(), nullable=True),
    sa.Column('client_shown_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('client_answered_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('attention_passed', sa.Boolean(), nullable=True),
    sa.Column('received_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint('watched_ms >= 0', name=op.f('ck_answer_watched_ms_nonnegative')),
    sa.ForeignKeyConstraint(['participant_id'], ['participant.id'], name=op.f('fk_answer_participant_id_participant'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['trial_id'], ['trial.id'], name=op.f('fk_answer_trial_id_trial'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_answer')),
    sa.UniqueConstraint('trial_id', name=op.f('uq_answer_trial_id'))
    )
    with op.batch_alter_table('answer', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_answer_participant_id'), ['participant_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('answer', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_answer_participant_id'))

    op.drop_table('answer')
    with op.batch_alter_table('trial', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_trial_stimulus_id'))
        batch_op.drop_index(batch_op.f('ix_trial_participant_id'))

    op.drop_table('trial')
    with op.batch_alter_table('stimulus', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_stimulus_study_id'))
        batch_op.drop_index(batch_op.f('ix_stimulus_dataset_id'))

    op.drop_table('stimulus')
    with op.batch_alter_table('session_token', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_session_token_participant_id'))

    op.drop_table('session_token')
    with op.batch_alter_table('participant', schema=None) as batch_op:
        batch_op.drop_index('ix_participant_study_id_status_last_active_at')
        batch_op.drop_index(batch_op.f('ix_participant_dataset_id'))

    op.drop_table('participant')
    with op.batch_alter_table('dataset', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_dataset_study_id'))

    op.drop_table('dataset')
    op.drop_table('study')
