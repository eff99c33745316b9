"""reference_passages: labelled reference passages of a crossing (train identification).

A stored passage labelled by an engineer with its train type, optional subtype and known
speed; deactivated rather than deleted. A partial unique index allows one active label per
passage. Portable across SQLite and PostgreSQL (CREATE/DROP of a table and indexes only).
Model: app/db/references.py.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-12 11:50:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "reference_passages",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("crossing_id", sa.Integer(), nullable=False),
        sa.Column("passage_id", sa.Integer(), nullable=False),
        sa.Column("train_type", sa.String(length=64), nullable=False),
        sa.Column("train_subtype", sa.String(length=64), nullable=True),
        sa.Column("speed_mps", sa.Float(), nullable=False),
        sa.Column("speed_source", sa.String(length=16), nullable=False),
        sa.Column("labelled_by", sa.String(length=128), nullable=False),
        sa.Column("labelled_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("active", sa.Boolean(), server_default=sa.true(), nullable=False),
        sa.Column("deactivated_by", sa.String(length=128), nullable=True),
        sa.Column("deactivated_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("speed_mps > 0", name=op.f("ck_reference_passages_speed_positive")),
        sa.ForeignKeyConstraint(
            ["crossing_id"], ["crossings.id"],
            name=op.f("fk_reference_passages_crossing_id_crossings"), ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["passage_id"], ["passages.id"],
            name=op.f("fk_reference_passages_passage_id_passages"), ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_reference_passages")),
    )
    op.create_index(
        "ix_reference_passages_crossing_id", "reference_passages", ["crossing_id"]
    )
    op.create_index(
        "uq_reference_passages_active", "reference_passages", ["passage_id"], unique=True,
        sqlite_where=sa.text("active"), postgresql_where=sa.text("active"),
    )


def downgrade() -> None:
    op.drop_index("uq_reference_passages_active", table_name="reference_passages")
    op.drop_index("ix_reference_passages_crossing_id", table_name="reference_passages")
    op.drop_table("reference_passages")
