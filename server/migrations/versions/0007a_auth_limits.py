"""Revoked API tokens are kept for a retention, then deleted: ``api_tokens.revoked_at``.

Tokens revoked before this migration get ``revoked_at`` = the time of the upgrade, so they are
deleted one retention (``Settings.revoked_token_retention_days``) after it.

Revision ID: 0007a_auth_limits
Revises: 0006
Create Date: 2026-12-22 13:00:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007a_auth_limits"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # plain ADD COLUMN (no batch copy of ``api_tokens``), then date the tokens already revoked
    op.add_column("api_tokens", sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True))
    op.execute(sa.text("UPDATE api_tokens SET revoked_at = CURRENT_TIMESTAMP WHERE revoked"))


def downgrade() -> None:
    # DROP COLUMN in place (SQLite >= 3.35), as 0004 and 0005 do
    op.execute("ALTER TABLE api_tokens DROP COLUMN revoked_at")
