"""Unit calibrations: read one, QA review of the whole unit, imucal's file."""
from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Query, status

from app.calibration.unit import imucal_calibration_info
from app.deps import QaUser, Reader, SessionDep
from app.routes.api_params import RecordId
from app.schemas import Message, ReviewCreate, UnitCalibrationDetail, UnitReviewPublic
from app.services import unit_calibrations

router = APIRouter(prefix="/unit-calibrations", tags=["unit calibrations"])


@router.get("/{unit_calibration_id}", response_model=UnitCalibrationDetail,
            responses={404: {"model": Message}})
def read_unit_calibration(session: SessionDep, _reader: Reader, unit_calibration_id: RecordId):
    return UnitCalibrationDetail.of(unit_calibrations.get(session, unit_calibration_id))


@router.post("/{unit_calibration_id}/reviews", response_model=UnitReviewPublic,
             status_code=status.HTTP_201_CREATED, responses={
                 404: {"model": Message},
                 409: {"model": Message, "description": "Already in that state."}})
def create_unit_review(session: SessionDep, user: QaUser, unit_calibration_id: RecordId,
                       body: ReviewCreate):
    """Approve or reject the unit calibration as a whole, as the logged-in reviewer."""
    event = unit_calibrations.review(session, unit_calibration_id, body.state, user.username,
                                     body.comment)
    session.commit()
    return event


@router.get("/{unit_calibration_id}/imucal", responses={404: {"model": Message}})
def read_imucal_file(session: SessionDep, _reader: Reader, unit_calibration_id: RecordId,
                     gyro_range: Literal["440", "2000"] = Query(
                         "440", description="imucal holds one gyroscope: which range.")
                     ) -> dict:
    """The unit calibration as imucal's TurntableCalibrationInfo JSON (load it with
    imucal.management.load_calibration_info); one file per gyro range."""
    row = unit_calibrations.get(session, unit_calibration_id)
    return imucal_calibration_info(row.model, gyro_range)
