"""Leaderboard pins: ``submissions.pinned_at`` (the owner's choice of a method's leaderboard row).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16 04:30:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # plain ADD COLUMN (no batch copy of ``submissions``): existing rows are simply not pinned
    op.add_column("submissions", sa.Column("pinned_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    # DROP COLUMN in place (SQLite >= 3.35), as 0004 does: no copy of the table
    op.execute("ALTER TABLE submissions DROP COLUMN pinned_at")
