"""Initial schema: crossings, gateways and keys, passages, versioned results, jobs.

Hand-reviewed autogenerate output; portable across SQLite and PostgreSQL (no batch mode
needed: only CREATE/DROP of tables and indexes).

Revision ID: 0001
Revises:
Create Date: 2026-12-12 08:50:29.967838+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0001'
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('crossings',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('code', sa.String(length=32), nullable=False),
    sa.Column('site', sa.String(length=128), nullable=True),
    sa.Column('name', sa.String(length=200), nullable=True),
    sa.Column('design', sa.String(length=32), nullable=True),
    sa.Column('rail_pad', sa.String(length=8), nullable=True),
    sa.Column('direction', sa.String(length=8), nullable=True),
    sa.Column('radius_m', sa.Float(), nullable=True),
    sa.Column('sensor_id', sa.String(length=64), nullable=True),
    sa.Column('disp_limit_mm', sa.Float(), server_default=sa.text('3.0'), nullable=False),
    sa.Column('installed_on', sa.Date(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("direction IN ('facing', 'trailing')", name=op.f('ck_crossings_direction')),
    sa.CheckConstraint("rail_pad IN ('soft', 'stiff')", name=op.f('ck_crossings_rail_pad')),
    sa.CheckConstraint('disp_limit_mm > 0', name=op.f('ck_crossings_disp_limit_positive')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_crossings')),
    sa.UniqueConstraint('code', name=op.f('uq_crossings_code'))
    )
    op.create_table('gateways',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=128), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_gateways')),
    sa.UniqueConstraint('name', name=op.f('uq_gateways_name'))
    )
    op.create_table('gateway_keys',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('gateway_id', sa.Integer(), nullable=True),
    sa.Column('name', sa.String(length=128), nullable=False),
    sa.Column('prefix', sa.String(length=32), nullable=False),
    sa.Column('key_hash', sa.String(length=255), nullable=False),
    sa.Column('revoked_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('last_used_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['gateway_id'], ['gateways.id'], name=op.f('fk_gateway_keys_gateway_id_gateways'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_gateway_keys')),
    sa.UniqueConstraint('prefix', name=op.f('uq_gateway_keys_prefix'))
    )
    op.create_index(op.f('ix_gateway_keys_gateway_id'), 'gateway_keys', ['gateway_id'], unique=False)

    op.create_table('passages',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('crossing_id', sa.Integer(), nullable=False),
    sa.Column('recorded_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('received_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('sha256', sa.String(length=64), nullable=False),
    sa.Column('size_bytes', sa.Integer(), nullable=False),
    sa.Column('format', sa.String(length=16), nullable=False),
    sa.Column('storage_key', sa.String(length=128), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('reject_reason', sa.Text(), nullable=True),
    sa.Column('algorithm_version', sa.String(length=64), nullable=True),
    sa.Column('fs_hz', sa.Float(), nullable=True),
    sa.Column('duration_s', sa.Float(), nullable=True),
    sa.Column('metadata', sa.JSON(), nullable=True),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("status IN ('queued', 'processing', 'done', 'rejected', 'failed')", name=op.f('ck_passages_status')),
    sa.ForeignKeyConstraint(['crossing_id'], ['crossings.id'], name=op.f('fk_passages_crossing_id_crossings'), ondelete='RESTRICT'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_passages')),
    sa.UniqueConstraint('crossing_id', 'sha256', name=op.f('uq_passages_crossing_id_sha256'))
    )
    op.create_index('ix_passages_crossing_id_recorded_at', 'passages', ['crossing_id', 'recorded_at', 'id'], unique=False)
    op.create_index('ix_passages_status', 'passages', ['status'], unique=False)

    op.create_table('gateway_key_crossings',
    sa.Column('gateway_key_id', sa.Integer(), nullable=False),
    sa.Column('crossing_id', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['crossing_id'], ['crossings.id'], name=op.f('fk_gateway_key_crossings_crossing_id_crossings'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['gateway_key_id'], ['gateway_keys.id'], name=op.f('fk_gateway_key_crossings_gateway_key_id_gateway_keys'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('gateway_key_id', 'crossing_id', name=op.f('pk_gateway_key_crossings'))
    )
    op.create_index(op.f('ix_gateway_key_crossings_crossing_id'), 'gateway_key_crossings', ['crossing_id'], unique=False)

    op.create_table('jobs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('passage_id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=32), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('max_attempts', sa.Integer(), nullable=False),
    sa.Column('run_after', sa.DateTime(timezone=True), nullable=False),
    sa.Column('lease_owner', sa.String(length=128), nullable=True),
    sa.Column('lease_expires_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('last_error', sa.Text(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.CheckConstraint("status IN ('queued', 'running', 'done', 'dead')", name=op.f('ck_jobs_status')),
    sa.CheckConstraint('attempts >= 0 AND max_attempts >= 1', name=op.f('ck_jobs_attempts')),
    sa.ForeignKeyConstraint(['passage_id'], ['passages.id'], name=op.f('fk_jobs_passage_id_passages'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_jobs'))
    )
    op.create_index('ix_jobs_passage_id', 'jobs', ['passage_id'], unique=False)
    op.create_index('ix_jobs_status_lease_expires_at', 'jobs', ['status', 'lease_expires_at'], unique=False)
    op.create_index('ix_jobs_status_run_after', 'jobs', ['status', 'run_after'], unique=False)

    op.create_table('passage_results',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('passage_id', sa.Integer(), nullable=False),
    sa.Column('algorithm_version', sa.String(length=64), nullable=False),
    sa.Column('is_current', sa.Boolean(), server_default=sa.false(), nullable=False),
    sa.Column('job_id', sa.Integer(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('reject_reason', sa.Text(), nullable=True),
    sa.Column('fs_hz', sa.Float(), nullable=False),
    sa.Column('duration_s', sa.Float(), nullable=False),
    sa.Column('peak_acc_g', sa.Float(), nullable=False),
    sa.Column('speed_mps', sa.Float(), nullable=True),
    sa.Column('speed_source', sa.String(length=16), nullable=True),
    sa.Column('speed_uncertainty_mps', sa.Float(), nullable=True),
    sa.Column('train_type', sa.String(length=64), nullable=True),
    sa.Column('train_subtype', sa.String(length=64), nullable=True),
    sa.Column('similarity', sa.Float(), nullable=True),
    sa.Column('similarities', sa.JSON(), nullable=True),
    sa.Column('reference_set_version', sa.String(length=64), nullable=True),
    sa.Column('cutoff_hz', sa.Float(), nullable=True),
    sa.Column('max_disp_mm', sa.Float(), nullable=True),
    sa.Column('mean_axle_max_disp_mm', sa.Float(), nullable=True),
    sa.Column('last_bogie_max_disp_mm', sa.Float(), nullable=True),
    sa.Column('band_rms_mm', sa.Float(), nullable=True),
    sa.Column('long_wave_energy_share', sa.Float(), nullable=True),
    sa.Column('quasi_static_max_disp_mm', sa.Float(), nullable=True),
    sa.Column('transient_end_s', sa.Float(), nullable=True),
    sa.Column('axle_count', sa.Integer(), nullable=False),
    sa.Column('bogie_count', sa.Integer(), nullable=False),
    sa.Column('flags', sa.JSON(), nullable=False),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.Column('axles', sa.JSON(), nullable=False),
    sa.Column('bogies', sa.JSON(), nullable=False),
    sa.Column('last_bogie_signature', sa.LargeBinary(), nullable=True),
    sa.CheckConstraint("status IN ('ok', 'rejected')", name=op.f('ck_passage_results_status')),
    sa.ForeignKeyConstraint(['passage_id'], ['passages.id'], name=op.f('fk_passage_results_passage_id_passages'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_passage_results')),
    sa.UniqueConstraint('passage_id', 'algorithm_version', name=op.f('uq_passage_results_passage_id_algorithm_version'))
    )
    op.create_index('uq_passage_results_current', 'passage_results', ['passage_id'], unique=True, sqlite_where=sa.text('is_current'), postgresql_where=sa.text('is_current'))



def downgrade() -> None:
    op.drop_index('uq_passage_results_current', table_name='passage_results', sqlite_where=sa.text('is_current'), postgresql_where=sa.text('is_current'))

    op.drop_table('passage_results')
    op.drop_index('ix_jobs_status_run_after', table_name='jobs')
    op.drop_index('ix_jobs_status_lease_expires_at', table_name='jobs')
    op.drop_index('ix_jobs_passage_id', table_name='jobs')

    op.drop_table('jobs')
    op.drop_index(op.f('ix_gateway_key_crossings_crossing_id'), table_name='gateway_key_crossings')

    op.drop_table('gateway_key_crossings')
    op.drop_index('ix_passages_status', table_name='passages')
    op.drop_index('ix_passages_crossing_id_recorded_at', table_name='passages')

    op.drop_table('passages')
    op.drop_index(op.f('ix_gateway_keys_gateway_id'), table_name='gateway_keys')

    op.drop_table('gateway_keys')
    op.drop_table('gateways')
    op.drop_table('crossings')
