"""jobs.started_at: when the current attempt was claimed (processing time for /metrics).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-12 10:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # Nullable: jobs claimed before this revision have no start time.
    op.add_column("jobs", sa.Column("started_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    # Batch mode: SQLite rebuilds the table, PostgreSQL runs ALTER TABLE ... DROP COLUMN.
    with op.batch_alter_table("jobs") as batch_op:
        batch_op.drop_column("started_at")
