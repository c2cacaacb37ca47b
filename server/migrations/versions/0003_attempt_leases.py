"""Attempt leases: ``scene_attempts.lease_until`` / ``holder`` (validation and aggregation use
scene ids -1 and -2), so a periodic sweep notices attempts whose worker is gone.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16 01:45:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("scene_attempts") as batch:
        batch.add_column(sa.Column("lease_until", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("holder", sa.String(length=200), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("scene_attempts") as batch:
        batch.drop_column("holder")
        batch.drop_column("lease_until")
