"""Devices: search, a unit's history, and its current approved conversion values."""
from __future__ import annotations

from fastapi import APIRouter, Query

from app.deps import Reader, SessionDep
from app.routes.api_errors import Responses
from app.routes.api_params import Offset
from app.schemas import DeviceCalibration, DeviceHistory, DevicePublic, Message
from app.services import calibrations, devices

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
    404: {"model": Message, "description": "Unknown device, or none of its calibrations "
          "is approved yet."}})
def read_device_calibration(session: SessionDep, _reader: Reader, serial: str) -> DeviceCalibration:
    """What a production line writes into the unit: per channel, the approved calibration of
    the newest calibration or re-run run."""
    return DeviceCalibration.from_current(*calibrations.current_for_device(session, serial))
