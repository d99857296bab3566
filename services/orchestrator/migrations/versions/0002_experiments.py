"""experiments: experiments, their searches (experiment x task x method x seed -> run) and retrainings

Only adds tables: an existing database keeps every run, step and candidate as it was.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-17 02:13:29.181525
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('experiments',
    sa.Column('id', sa.String(length=24), nullable=False),
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('state', sa.Enum('running', 'succeeded', 'failed', name='experiment_state', native_enum=False, create_constraint=True, length=16), nullable=False),
    sa.Column('stage', sa.String(length=16), nullable=False),
    sa.Column('spec', sa.JSON(), nullable=False),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('executions', sa.Integer(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_experiments'))
    )
    with op.batch_alter_table('experiments', schema=None) as batch_op:
        batch_op.create_index('ix_experiments_created', ['created_at'], unique=False)

    op.create_table('experiment_searches',
    sa.Column('experiment_id', sa.String(length=24), nullable=False),
    sa.Column('task', sa.String(length=32), nullable=False),
    sa.Column('method', sa.String(length=32), nullable=False),
    sa.Column('seed', sa.BigInteger(), nullable=False),
    sa.Column('run_id', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['experiment_id'], ['experiments.id'], name=op.f('fk_experiment_searches_experiment_id_experiments'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_experiment_searches_run_id_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('experiment_id', 'task', 'method', 'seed', name=op.f('pk_experiment_searches')),
    sa.UniqueConstraint('run_id', name=op.f('uq_experiment_searches_run_id'))
    )
    op.create_table('experiment_trainings',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('experiment_id', sa.String(length=24), nullable=False),
    sa.Column('slot', sa.String(length=200), nullable=False),
    sa.Column('task', sa.String(length=32), nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('method', sa.String(length=32), nullable=True),
    sa.Column('morphology', sa.String(length=32), nullable=False),
    sa.Column('reward', sa.String(length=32), nullable=False),
    sa.Column('search_seed', sa.BigInteger(), nullable=False),
    sa.Column('source_candidate_id', sa.String(length=128), nullable=True),
    sa.Column('repeat', sa.Integer(), nullable=False),
    sa.Column('seed', sa.BigInteger(), nullable=False),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.Column('reward_source', sa.Text(), nullable=True),
    sa.Column('job_sha256', sa.String(length=64), nullable=False),
    sa.Column('candidate_id', sa.String(length=128), nullable=False),
    sa.Column('state', sa.Enum('pending', 'succeeded', 'failed', name='training_state', native_enum=False, create_constraint=True, length=16), nullable=False),
    sa.Column('s', sa.Float(), nullable=True),
    sa.Column('s_3d', sa.Float(), nullable=True),
    sa.Column('metrics', sa.JSON(), nullable=False),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('artifact_dir', sa.String(length=500), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['experiment_id'], ['experiments.id'], name=op.f('fk_experiment_trainings_experiment_id_experiments'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_experiment_trainings')),
    sa.UniqueConstraint('experiment_id', 'slot', name='uq_experiment_trainings_slot')
    )
    with op.batch_alter_table('experiment_trainings', schema=None) as batch_op:
        batch_op.create_index('ix_experiment_trainings_job', ['experiment_id', 'job_sha256'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('experiment_trainings', schema=None) as batch_op:
        batch_op.drop_index('ix_experiment_trainings_job')

    op.drop_table('experiment_trainings')
    op.drop_table('experiment_searches')
    with op.batch_alter_table('experiments', schema=None) as batch_op:
        batch_op.drop_index('ix_experiments_created')

    op.drop_table('experiments')
