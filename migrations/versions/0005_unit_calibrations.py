"""Unit calibrations: one model per unit (immutable, versioned per device) and their QA reviews.

Revision ID: 0005_unit_calibrations
Revises: 0004_quality
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005_unit_calibrations"
down_revision = "0004_quality"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "unit_calibrations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("device_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("plan", sa.String(length=64), nullable=False),
        sa.Column("algorithm_version", sa.String(length=32), nullable=False),
        sa.Column("run_ids", sa.JSON(), nullable=False),
        sa.Column("flag_count", sa.Integer(), nullable=False),
        sa.Column("record", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("created_by", sa.String(length=128), nullable=False),
        sa.Column("qa_state", sa.String(length=16), nullable=False),
        sa.ForeignKeyConstraint(["device_id"], ["devices.id"]),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("device_id", "version", name="uq_unit_calibrations_device_version"))
    op.create_table(
        "unit_calibration_reviews",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("unit_calibration_id", sa.Integer(), nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("reviewer", sa.String(length=128), nullable=False),
        sa.Column("comment", sa.Text(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["unit_calibration_id"], ["unit_calibrations.id"]),
        sa.PrimaryKeyConstraint("id"))
    with op.batch_alter_table("unit_calibration_reviews", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_unit_calibration_reviews_unit_calibration_id"),
                              ["unit_calibration_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("unit_calibration_reviews", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_unit_calibration_reviews_unit_calibration_id"))
    op.drop_table("unit_calibration_reviews")
    op.drop_table("unit_calibrations")
