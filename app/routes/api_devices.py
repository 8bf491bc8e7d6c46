"""Devices: search, a unit's history, and its current approved conversion values."""
from __future__ import annotations

from datetime import datetime

from fastapi import APIRouter, Query, status

from app.deps import QaUser, Reader, SessionDep
from app.models import as_utc
from app.routes.api_errors import Responses
from app.routes.api_params import Offset
from app.schemas import (
    ChannelValues,
    Completeness,
    DeviceCalibration,
    DeviceHistory,
    DevicePublic,
    Message,
    UnitCalibrationDetail,
    UnitCalibrationPublic,
)
from app.services import calibrations, devices, unit_calibrations

router = APIRouter(prefix="/devices", tags=["devices"])
NOT_FOUND: Responses = {404: {"model": Message, "description": "No device with that serial."}}


@router.get("", response_model=list[DevicePublic])
def read_devices(session: SessionDep, _reader: Reader, q: str | None = Query(None, max_length=32,
                 description="Part of a serial, any case."),
                 limit: int = Query(100, ge=1, le=1000), offset: Offset = 0) -> list:
    return [DevicePublic.model_validate(d).model_copy(update={"run_count": n})
            for d, n in devices.search_devices(session, q, limit, offset)]


@router.get("/{serial}", response_model=DeviceHistory, responses=NOT_FOUND)
def read_device(session: SessionDep, _reader: Reader, serial: str) -> DeviceHistory:
    """The unit and every run on it, newest first, with every calibration version."""
    return DeviceHistory.from_history(*devices.device_history(session, serial))


@router.get("/{serial}/calibration", response_model=DeviceCalibration, responses={
    404: {"model": Message, "description": "Unknown device, or no unit calibration was "
          "approved (then): the message says what the plan still needs."},
    422: {"model": Message, "description": "A malformed `at`, or a model without a plan."}})
def read_device_calibration(session: SessionDep, _reader: Reader, serial: str,
                            at: datetime | None = Query(None, description="ISO 8601 date or "
                                                        "time: the unit calibration in force "
                                                        "then (default: now).")
                            ) -> DeviceCalibration:
    """What a production line writes into the unit: its unit calibration in force, whole,
    with the plan's completeness."""
    when = as_utc(at) if at is not None else None
    row, state = unit_calibrations.in_force(session, serial, when)
    return DeviceCalibration(device_serial=row.device.serial, at=when,
                             approved_at=unit_calibrations.approved_at(row, when),
                             unit_calibration=UnitCalibrationDetail.of(row),
                             completeness=Completeness.of(state))


@router.get("/{serial}/completeness", response_model=Completeness, responses=NOT_FOUND)
def read_device_completeness(session: SessionDep, _reader: Reader, serial: str) -> Completeness:
    """The plan's items: missing, captured or approved, and the next mounting to run."""
    return Completeness.of(unit_calibrations.plan_state(session,
                                                        devices.get_device(session, serial)))


@router.get("/{serial}/unit-calibrations", response_model=list[UnitCalibrationPublic],
            responses=NOT_FOUND)
def read_unit_calibrations(session: SessionDep, _reader: Reader, serial: str) -> list:
    """Every version of the unit's calibration, newest first."""
    return [UnitCalibrationPublic.of(r)
            for r in unit_calibrations.list_for_device(session, serial)]


@router.post("/{serial}/unit-calibrations", response_model=UnitCalibrationDetail,
             status_code=status.HTTP_201_CREATED, responses={
                 404: {"model": Message},
                 409: {"model": Message, "description": "The plan is incomplete: the message "
                       "lists what is missing."},
                 422: {"model": Message, "description": "The runs cannot make one model "
                       "(different units, ...)."}})
def create_unit_calibration(session: SessionDep, user: QaUser, serial: str
                            ) -> UnitCalibrationDetail:
    """Fit a new version of the unit's model from its plan's completed runs."""
    row = unit_calibrations.compute(session, serial, user.username)
    session.commit()
    return UnitCalibrationDetail.of(row)


@router.get("/{serial}/channel-values", response_model=ChannelValues, responses={
    404: {"model": Message, "description": "Unknown device, or none of its per-channel "
          "calibrations is approved yet."}})
def read_channel_values(session: SessionDep, _reader: Reader, serial: str) -> ChannelValues:
    """Per-channel history: per channel, the approved aligned calibration of the newest
    calibration or re-run run (superseded for production by the unit calibration)."""
    return ChannelValues.from_current(*calibrations.current_for_device(session, serial))
