"""Response bodies of the quality-system API (app/routes/api_quality.py)."""
from __future__ import annotations

from datetime import date

from pydantic import BaseModel, ConfigDict, Field


class EquipmentPublic(BaseModel):
    id: int
    station: str
    kind: str = Field(description="turntable | radius_gauge")
    identifier: str
    certificate_number: str | None = Field(description="The certificate in force, if any.")
    calibrated_by: str | None
    calibrated_on: date | None
    due_on: date | None
    state: str = Field(description="in date | due soon | overdue | no certificate")
    days_left: int | None


class UnitDuePublic(BaseModel):
    device_serial: str
    device_model: str | None
    calibrated_on: date = Field(description="The run date of the oldest value in force.")
    interval_days: int | None
    due_on: date | None
    days_left: int | None
    state: str = Field(description="in date | due soon | overdue | no interval")


class CapabilityRow(BaseModel):
    device_model: str
    channel: str
    quantity: str
    units: str | None
    limits_version: int
    low: float | None
    high: float | None
    n: int
    mean: float | None
    std: float | None = Field(description="Sample standard deviation (n - 1).")
    cp: float | None
    cpk: float | None
    pass_: int = Field(alias="pass", serialization_alias="pass")
    marginal: int
    fail: int
    yield_: float | None = Field(alias="yield", serialization_alias="yield",
                                 description="(pass + marginal) / n")
    period_start: date
    period_end: date = Field(description="Exclusive.")


class VerificationResultPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    channel: str
    quantity: str
    criterion: str = Field(description="uncertainty (combined expanded, k = 2) | tolerance")
    measured: float | None
    reference: float | None = Field(description="The calibration in force's value.")
    difference: float | None
    allowed: float | None = Field(description="The bound on |measured - reference|.")
    outcome: str = Field(description="pass | fail | none (nothing to compare with)")
    calibration_id: int = Field(description="The verification run's fresh calibration.")
    reference_calibration_id: int | None
    limits_version: int


class VerificationPublic(BaseModel):
    run_id: int
    outcome: str = Field(description="fail if any quantity fails, pass if every one passes, "
                         "none if nothing could be compared")
    results: list[VerificationResultPublic] = Field(
        description="Of the run's newest calibration version of each channel.")
