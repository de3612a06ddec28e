"""Jobs, analysis runs and gait labels, cached features, model versions and the active model (engineer G).

The active model is a single-row pointer (slot "default") so activation is one UPDATE.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-12 13:23:18.625748
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0003'
down_revision: str | Sequence[str] | None = '0002'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('job',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=32), nullable=False),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('progress', sa.Float(), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('max_attempts', sa.Integer(), nullable=False),
    sa.Column('result', sa.JSON(), nullable=True),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('requested_by_id', sa.Integer(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('heartbeat_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.CheckConstraint("status IN ('queued', 'running', 'succeeded', 'failed')", name=op.f('ck_job_status_allowed')),
    sa.CheckConstraint('attempts >= 0 AND max_attempts >= 1', name=op.f('ck_job_attempts_valid')),
    sa.CheckConstraint('progress >= 0 AND progress <= 1', name=op.f('ck_job_progress_in_unit_range')),
    sa.ForeignKeyConstraint(['requested_by_id'], ['user.id'], name=op.f('fk_job_requested_by_id_user'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_job'))
    )
    with op.batch_alter_table('job', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_job_requested_by_id'), ['requested_by_id'], unique=False)
        batch_op.create_index('ix_job_status_heartbeat_at', ['status', 'heartbeat_at'], unique=False)

    op.create_table('analysis_run',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=False),
    sa.Column('job_id', sa.Integer(), nullable=True),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.Column('result', sa.JSON(), nullable=False),
    sa.Column('n_gaits', sa.Integer(), nullable=False),
    sa.Column('n_participants', sa.Integer(), nullable=False),
    sa.Column('n_ratings', sa.Integer(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['job_id'], ['job.id'], name=op.f('fk_analysis_run_job_id_job'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['study_id'], ['study.id'], name=op.f('fk_analysis_run_study_id_study'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_analysis_run'))
    )
    with op.batch_alter_table('analysis_run', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_analysis_run_job_id'), ['job_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_analysis_run_study_id'), ['study_id'], unique=False)

    op.create_table('gait_label',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('analysis_run_id', sa.Integer(), nullable=False),
    sa.Column('stimulus_id', sa.Integer(), nullable=False),
    sa.Column('n_raters', sa.Integer(), nullable=False),
    sa.Column('mean_submissive', sa.Float(), nullable=False),
    sa.Column('mean_withdrawn', sa.Float(), nullable=False),
    sa.Column('mean_dominant', sa.Float(), nullable=False),
    sa.Column('mean_confident', sa.Float(), nullable=False),
    sa.Column('score', sa.Float(), nullable=False),
    sa.Column('r', sa.Float(), nullable=False),
    sa.Column('level5', sa.String(length=2), nullable=False),
    sa.Column('level3', sa.String(length=1), nullable=False),
    sa.CheckConstraint("level3 IN ('S', 'N', 'D')", name=op.f('ck_gait_label_level3_allowed')),
    sa.CheckConstraint("level5 IN ('HS', 'S', 'N', 'D', 'HD')", name=op.f('ck_gait_label_level5_allowed')),
    sa.CheckConstraint('r >= -1 AND r <= 1', name=op.f('ck_gait_label_r_in_range')),
    sa.ForeignKeyConstraint(['analysis_run_id'], ['analysis_run.id'], name=op.f('fk_gait_label_analysis_run_id_analysis_run'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['stimulus_id'], ['stimulus.id'], name=op.f('fk_gait_label_stimulus_id_stimulus'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_gait_label')),
    sa.UniqueConstraint('analysis_run_id', 'stimulus_id', name=op.f('uq_gait_label_analysis_run_id_stimulus_id'))
    )
    with op.batch_alter_table('gait_label', schema=None) as batch_op:
        batch_op.create_index('ix_gait_label_analysis_run_id_level5', ['analysis_run_id', 'level5'], unique=False)
        batch_op.create_index(batch_op.f('ix_gait_label_stimulus_id'), ['stimulus_id'], unique=False)

    op.create_table('model_version',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=True),
    sa.Column('job_id', sa.Integer(), nullable=True),
    sa.Column('label_source_run_id', sa.Integer(), nullable=True),
    sa.Column('artifact', sa.LargeBinary(), nullable=False),
    sa.Column('artifact_sha256', sa.String(length=64), nullable=False),
    sa.Column('feature_version', sa.String(length=64), nullable=False),
    sa.Column('feature_names', sa.JSON(), nullable=False),
    sa.Column('training_gait_ids', sa.JSON(), nullable=False),
    sa.Column('n_train', sa.Integer(), nullable=False),
    sa.Column('accuracy3', sa.Float(), nullable=True),
    sa.Column('accuracy5', sa.Float(), nullable=True),
    sa.Column('metrics', sa.JSON(), nullable=False),
    sa.Column('trained_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['job_id'], ['job.id'], name=op.f('fk_model_version_job_id_job'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['label_source_run_id'], ['analysis_run.id'], name=op.f('fk_model_version_label_source_run_id_analysis_run'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['study_id'], ['study.id'], name=op.f('fk_model_version_study_id_study'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_model_version')),
    sa.UniqueConstraint('job_id', name=op.f('uq_model_version_job_id'))
    )
    with op.batch_alter_table('model_version', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_model_version_label_source_run_id'), ['label_source_run_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_model_version_study_id'), ['study_id'], unique=False)

    op.create_table('stimulus_feature',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('stimulus_id', sa.Integer(), nullable=False),
    sa.Column('feature_version', sa.String(length=64), nullable=False),
    sa.Column('values', sa.JSON(), nullable=False),
    sa.Column('computed_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['stimulus_id'], ['stimulus.id'], name=op.f('fk_stimulus_feature_stimulus_id_stimulus'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_stimulus_feature')),
    sa.UniqueConstraint('stimulus_id', 'feature_version', name=op.f('uq_stimulus_feature_stimulus_id_feature_version'))
    )
    op.create_table('active_model',
    sa.Column('slot', sa.String(length=32), nullable=False),
    sa.Column('model_version_id', sa.Integer(), nullable=False),
    sa.Column('activated_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['model_version_id'], ['model_version.id'], name=op.f('fk_active_model_model_version_id_model_version'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('slot', name=op.f('pk_active_model'))
    )
    with op.batch_alter_table('active_model', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_active_model_model_version_id'), ['model_version_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('active_model', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_active_model_model_version_id'))

    op.drop_table('active_model')
    op.drop_table('stimulus_feature')
    with op.batch_alter_table('model_version', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_model_version_study_id'))
        batch_op.drop_index(batch_op.f('ix_model_version_label_source_run_id'))

    op.drop_table('model_version')
    with op.batch_alter_table('gait_label', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_gait_label_stimulus_id'))
        batch_op.drop_index('ix_gait_label_analysis_run_id_level5')

    op.drop_table('gait_label')
    with op.batch_alter_table('analysis_run', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_analysis_run_study_id'))
        batch_op.drop_index(batch_op.f('ix_analysis_run_job_id'))

    op.drop_table('analysis_run')
    with op.batch_alter_table('job', schema=None) as batch_op:
        batch_op.drop_index('ix_job_status_heartbeat_at')
        batch_op.drop_index(batch_op.f('ix_job_requested_by_id'))

    op.drop_table('job')
