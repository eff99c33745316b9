"""passages.uploaded_by_key_id / uploaded_by_user_id: who uploaded a passage.

A gateway upload records the gateway key, a signed-in (or token) upload the user; uploads
with the bootstrap admin token have neither. Both are nullable (passages stored before this
revision have no recorded uploader) and set to NULL if the key or user row is ever deleted
(keys and users are normally revoked/disabled, never deleted, so the link survives).

Batch mode: SQLite rebuilds the table to add the foreign keys, PostgreSQL runs ALTER TABLE.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-12 11:40:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("passages") as batch_op:
        batch_op.add_column(sa.Column("uploaded_by_key_id", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("uploaded_by_user_id", sa.Integer(), nullable=True))
        batch_op.create_foreign_key(
            op.f("fk_passages_uploaded_by_key_id_gateway_keys"),
            "gateway_keys",
            ["uploaded_by_key_id"],
            ["id"],
            ondelete="SET NULL",
        )
        batch_op.create_foreign_key(
            op.f("fk_passages_uploaded_by_user_id_users"),
            "users",
            ["uploaded_by_user_id"],
            ["id"],
            ondelete="SET NULL",
        )


def downgrade() -> None:
    with op.batch_alter_table("passages") as batch_op:
        batch_op.drop_constraint(
            op.f("fk_passages_uploaded_by_user_id_users"), type_="foreignkey"
        )
        batch_op.drop_constraint(
            op.f("fk_passages_uploaded_by_key_id_gateway_keys"), type_="foreignkey"
        )
        batch_op.drop_column("uploaded_by_user_id")
        batch_op.drop_column("uploaded_by_key_id")
