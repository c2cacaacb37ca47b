"""Per-benchmark hidden-set options: ``benchmark_options`` (the Ladder, the private part and its
server-side secret, when the private ranking was revealed). A benchmark without a row has every
option off, so existing benchmarks keep their boards as they were.

Revision ID: 0007c_hidden_set
Revises: 0006
Create Date: 2026-12-22 12:50:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007c_hidden_set"
down_revision = "0007a_auth_limits"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "benchmark_options",
        sa.Column("benchmark_id", sa.Integer, sa.ForeignKey("benchmarks.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("ladder", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("private_split", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("split_secret", sa.String(64), nullable=True),
        sa.Column("private_revealed_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("benchmark_options")
