"""The lab's quality system: versioned acceptance limits (per device model, with how a
verification judges each quantity), the limits version each calibration was judged by, the
stations' reference equipment and its calibration certificates, the equipment each run used,
recalibration intervals per device model, and verification results.

Existing limit rows become version 1 (the seed of 0002), for every device model ("*"), and
every stored calibration is recorded as judged by version 1. The verification criteria seeded
here, like 0002's figures, are written out so this migration never changes with the code:
- sensitivity: a tolerance of 1 % of the datasheet value (gyro 4.5X output 0.037, plain
  output 0.0082 lsb/(deg/s); accelerometer 2.56 lsb/g). A unit drifting more than that needs
  recalibrating, whatever the uncertainty of a single run.
- zero offset: a tolerance of 10 lsb on the gyros (about 2.7 deg/s on the 4.5X output) and
  4 lsb (about 16 mg) on the accelerometers: a zero offset moves with temperature and bias
  walk between runs by more than one run's standard error says.
Only these two quantities are verified (app/services/verification.py); the other rows keep
the default criterion, the combined expanded uncertainty, for when they are.
Recalibration interval: 365 days for every device model ("*") until QA sets one per model.

Revision ID: 0004_quality
Revises: 0003_users_tokens
"""
from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa
from alembic import op

revision = "0004_quality"
down_revision = "0003_users_tokens"
branch_labels = None
depends_on = None

# (sensor_kind, channel_glob, quantity) -> (verify_by, verify_tolerance)
VERIFY = {
    ("gyroscope", "gyro_*_440", "sensitivity"): ("tolerance", 0.037),
    ("gyroscope", "gyro_*_2000", "sensitivity"): ("tolerance", 0.0082),
    ("accelerometer", "acc_*", "sensitivity"): ("tolerance", 2.56),
    ("gyroscope", "gyro_*_440", "zero_offset_lsb"): ("tolerance", 10.0),
    ("gyroscope", "gyro_*_2000", "zero_offset_lsb"): ("tolerance", 10.0),
    ("accelerometer", "acc_*", "zero_offset_lsb"): ("tolerance", 4.0),
}
SEED_INTERVAL_DAYS = 365


def upgrade() -> None:
    now = datetime.now(UTC)
    versions = op.create_table(
        "limit_versions",
        sa.Column("version", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("created_by", sa.String(length=128), nullable=False),
        sa.Column("comment", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("version"))
    op.bulk_insert(versions, [{"version": 1, "created_at": now, "created_by": "migration 0002",
                               "comment": "seed: datasheet figures and lab practice"}])

    with op.batch_alter_table("acceptance_limits", schema=None) as batch_op:
        batch_op.add_column(sa.Column("version", sa.Integer(), nullable=False,
                                      server_default="1"))
        batch_op.add_column(sa.Column("device_model", sa.String(length=64), nullable=False,
                                      server_default="*"))
        batch_op.add_column(sa.Column("verify_by", sa.String(length=16), nullable=False,
                                      server_default="uncertainty"))
        batch_op.add_column(sa.Column("verify_tolerance", sa.Float(), nullable=True))
        batch_op.drop_constraint("uq_acceptance_limits_kind_glob_quantity_role", type_="unique")
        batch_op.create_unique_constraint(
            "uq_acceptance_limits_version_row",
            ["version", "device_model", "sensor_kind", "channel_glob", "quantity", "role"])
        batch_op.create_foreign_key("fk_acceptance_limits_version", "limit_versions",
                                    ["version"], ["version"])
        batch_op.create_index("ix_acceptance_limits_version", ["version"], unique=False)
    limits = sa.table("acceptance_limits", sa.column("sensor_kind", sa.String),
                      sa.column("channel_glob", sa.String), sa.column("quantity", sa.String),
                      sa.column("verify_by", sa.String), sa.column("verify_tolerance", sa.Float))
    for (kind, glob, quantity), (verify_by, tolerance) in VERIFY.items():
        op.execute(limits.update().where(limits.c.sensor_kind == kind,
                                         limits.c.channel_glob == glob,
                                         limits.c.quantity == quantity)
                   .values(verify_by=verify_by, verify_tolerance=tolerance))
    # The defaults were for the rows already there; new rows always say what they are.
    with op.batch_alter_table("acceptance_limits", schema=None) as batch_op:
        for name in ("version", "device_model", "verify_by"):
            batch_op.alter_column(name, server_default=None)

    with op.batch_alter_table("calibrations", schema=None) as batch_op:
        batch_op.add_column(sa.Column("limits_version", sa.Integer(), nullable=False,
                                      server_default="1"))
        batch_op.create_foreign_key("fk_calibrations_limits_version", "limit_versions",
                                    ["limits_version"], ["version"])
    with op.batch_alter_table("calibrations", schema=None) as batch_op:
        batch_op.alter_column("limits_version", server_default=None)

    op.create_table(
        "equipment",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("station_id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("identifier", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("created_by", sa.String(length=128), nullable=False),
        sa.Column("retired_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(["station_id"], ["stations.id"]),
        sa.PrimaryKeyConstraint("id"))
    with op.batch_alter_table("equipment", schema=None) as batch_op:
        batch_op.create_index("ix_equipment_station_id", ["station_id"], unique=False)
    op.create_table(
        "equipment_calibrations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("equipment_id", sa.Integer(), nullable=False),
        sa.Column("certificate_number", sa.String(length=64), nullable=False),
        sa.Column("calibrated_by", sa.String(length=128), nullable=False),
        sa.Column("calibrated_on", sa.Date(), nullable=False),
        sa.Column("interval_days", sa.Integer(), nullable=False),
        sa.Column("due_on", sa.Date(), nullable=False),
        sa.Column("recorded_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("recorded_by", sa.String(length=128), nullable=False),
        sa.ForeignKeyConstraint(["equipment_id"], ["equipment.id"]),
        sa.PrimaryKeyConstraint("id"))
    with op.batch_alter_table("equipment_calibrations", schema=None) as batch_op:
        batch_op.create_index("ix_equipment_calibrations_equipment_id", ["equipment_id"],
                              unique=False)
    op.create_table(
        "run_references",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("equipment_id", sa.Integer(), nullable=False),
        sa.Column("equipment_calibration_id", sa.Integer(), nullable=True),
        sa.Column("in_date", sa.Boolean(), nullable=False),
        sa.Column("overridden_by", sa.String(length=128), nullable=True),
        sa.Column("override_reason", sa.Text(), nullable=True),
        sa.ForeignKeyConstraint(["equipment_calibration_id"], ["equipment_calibrations.id"]),
        sa.ForeignKeyConstraint(["equipment_id"], ["equipment.id"]),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"]),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("run_id", "equipment_id", name="uq_run_references"))
    with op.batch_alter_table("run_references", schema=None) as batch_op:
        batch_op.create_index("ix_run_references_run_id", ["run_id"], unique=False)
    intervals = op.create_table(
        "recalibration_intervals",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("device_model", sa.String(length=64), nullable=False),
        sa.Column("interval_days", sa.Integer(), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_by", sa.String(length=128), nullable=False),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("device_model"))
    op.bulk_insert(intervals, [{"device_model": "*", "interval_days": SEED_INTERVAL_DAYS,
                                "updated_at": now, "updated_by": "migration 0004"}])
    op.create_table(
        "verification_results",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("calibration_id", sa.Integer(), nullable=False),
        sa.Column("reference_calibration_id", sa.Integer(), nullable=True),
        sa.Column("channel", sa.String(length=32), nullable=False),
        sa.Column("quantity", sa.String(length=32), nullable=False),
        sa.Column("criterion", sa.String(length=16), nullable=False),
        sa.Column("measured", sa.Float(), nullable=True),
        sa.Column("reference", sa.Float(), nullable=True),
        sa.Column("allowed", sa.Float(), nullable=True),
        sa.Column("outcome", sa.String(length=16), nullable=False),
        sa.Column("limits_version", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["calibration_id"], ["calibrations.id"]),
        sa.ForeignKeyConstraint(["reference_calibration_id"], ["calibrations.id"]),
        sa.ForeignKeyConstraint(["limits_version"], ["limit_versions.version"]),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"]),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("calibration_id", "quantity", name="uq_verification_results"))
    with op.batch_alter_table("verification_results", schema=None) as batch_op:
        batch_op.create_index("ix_verification_results_run_id", ["run_id"], unique=False)


def downgrade() -> None:
    op.drop_table("verification_results")
    op.drop_table("recalibration_intervals")
    op.drop_table("run_references")
    op.drop_table("equipment_calibrations")
    op.drop_table("equipment")
    with op.batch_alter_table("calibrations", schema=None) as batch_op:
        batch_op.drop_constraint("fk_calibrations_limits_version", type_="foreignkey")
        batch_op.drop_column("limits_version")
    # Only version 1 fits the old one-row-per-limit table; later versions are dropped.
    op.execute("DELETE FROM acceptance_limits WHERE version <> 1")
    with op.batch_alter_table("acceptance_limits", schema=None) as batch_op:
        batch_op.drop_index("ix_acceptance_limits_version")
        batch_op.drop_constraint("fk_acceptance_limits_version", type_="foreignkey")
        batch_op.drop_constraint("uq_acceptance_limits_version_row", type_="unique")
        batch_op.create_unique_constraint("uq_acceptance_limits_kind_glob_quantity_role",
                                          ["sensor_kind", "channel_glob", "quantity", "role"])
        for name in ("verify_tolerance", "verify_by", "device_model", "version"):
            batch_op.drop_column(name)
    op.drop_table("limit_versions")
