"""Acceptance limits per sensor kind and channel (app/services/limits.py), with seed values.

The seed figures are written here, not imported, so this migration never changes when the
code does. Sources:
- gyro 4.5X (+-440 deg/s) outputs: datasheet zero-rate 2211.84 lsb and 3.719168 lsb/(deg/s)
  (1.35 V and 2.27 mV/(deg/s) on a 12-bit ADC with a 2.5 V reference). The paper's Table II
  shows offsets 2169-2379 lsb on real units; the band 2000-2425 keeps them in with the top one
  marginal. Sensitivity +-10 % of the datasheet value.
- gyro plain (+-2000 deg/s) outputs: about 0.82 lsb/(deg/s) (inferred, docs/hardware.md);
  +-10 %. Same zero-rate output.
- accelerometer ADXL345 +-2 g, 10-bit: 230-282 lsb/g (datasheet min/max); 0 g offset within
  +-150 mg, i.e. about +-38 lsb at 256 lsb/g.
- nonlinearity: at most 1 % of full scale for every sensor, marginal from 0.8 %.
These are the lab's starting point; QA edits the rows as it learns its units.

Revision ID: 0002_limits
Revises: 0001
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002_limits"
down_revision = "0001"
branch_labels = None
depends_on = None

# (sensor_kind, channel_glob, role, quantity, low, high, units, marginal_band, source).
# role "any": also the engine's cross-axis channels; "aligned": only the channel whose
# sensing axis is on the stimulus (a cross-axis sensitivity is near zero by design).
SEED = [
    ("gyroscope", "gyro_*_440", "any", "zero_offset_lsb", 2000.0, 2425.0, "lsb", 50.0,
     "datasheet 2211.84 lsb; paper Table II spread 2169-2379 lsb"),
    ("gyroscope", "gyro_*_440", "aligned", "sensitivity", 3.347, 4.091, "lsb/(deg/s)", 0.1,
     "datasheet 3.719168 lsb/(deg/s) +-10 %"),
    ("gyroscope", "gyro_*_2000", "any", "zero_offset_lsb", 2000.0, 2425.0, "lsb", 50.0,
     "datasheet 2211.84 lsb (same zero-rate output as the 4.5X output)"),
    ("gyroscope", "gyro_*_2000", "aligned", "sensitivity", 0.738, 0.902, "lsb/(deg/s)", 0.02,
     "about 0.82 lsb/(deg/s) +-10 % (inferred from the datasheet)"),
    ("gyroscope", "*", "aligned", "nonlinearity_pct_fs", None, 1.0, "%FS", 0.2,
     "lab practice: 1 % of full scale"),
    ("accelerometer", "acc_*", "any", "zero_offset_lsb", -38.0, 38.0, "lsb", 8.0,
     "ADXL345 0 g offset +-150 mg at 256 lsb/g"),
    ("accelerometer", "acc_*", "aligned", "sensitivity", 230.0, 282.0, "lsb/g", 8.0,
     "ADXL345 +-2 g 10-bit: 230-282 lsb/g"),
    ("accelerometer", "*", "aligned", "nonlinearity_pct_fs", None, 1.0, "%FS", 0.2,
     "lab practice: 1 % of full scale"),
]


def upgrade() -> None:
    table = op.create_table(
        "acceptance_limits",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("sensor_kind", sa.String(length=32), nullable=False),
        sa.Column("channel_glob", sa.String(length=32), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("quantity", sa.String(length=32), nullable=False),
        sa.Column("low", sa.Float(), nullable=True),
        sa.Column("high", sa.Float(), nullable=True),
        sa.Column("units", sa.String(length=24), nullable=False),
        sa.Column("marginal_band", sa.Float(), nullable=False),
        sa.Column("source", sa.Text(), nullable=True),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("sensor_kind", "channel_glob", "quantity", "role",
                            name="uq_acceptance_limits_kind_glob_quantity_role"),
    )
    keys = ("sensor_kind", "channel_glob", "role", "quantity", "low", "high", "units",
            "marginal_band", "source")
    op.bulk_insert(table, [dict(zip(keys, row)) for row in SEED])


def downgrade() -> None:
    op.drop_table("acceptance_limits")
