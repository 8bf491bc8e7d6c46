"""The operator's abort reason kept on the run (issue 15), not only in the audit log.

Revision ID: 0006_abort_reason
Revises: 0005_unit_calibrations
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006_abort_reason"
down_revision = "0005_unit_calibrations"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("abort_reason", sa.Text(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("abort_reason")
