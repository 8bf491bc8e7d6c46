"""Calibrations: read, re-analyse a run (adds a version), and QA review."""
from __future__ import annotations

from fastapi import APIRouter, status

from app.deps import QaUser, Reader, SessionDep
from app.routes.api_params import RecordId
from app.schemas import (
    CalibrationDetail,
    CalibrationPublic,
    Message,
    Reanalyse,
    ReviewCreate,
    ReviewPublic,
)
from app.services import calibrations

router = APIRouter(tags=["calibrations"])


@router.get("/runs/{run_id}/calibrations", response_model=list[CalibrationPublic],
            responses={404: {"model": Message}})
def read_run_calibrations(session: SessionDep, _reader: Reader, run_id: RecordId) -> list:
    """Every version of every channel of the run."""
    return calibrations.list_for_run(session, run_id)


@router.post("/runs/{run_id}/calibrations", response_model=list[CalibrationPublic],
             status_code=status.HTTP_201_CREATED, responses={
                 404: {"model": Message}, 409: {"model": Message, "description":
                                                "The run is not completed."},
                 422: {"model": Message, "description": "The engine cannot analyse it."}})
def reanalyse_run(session: SessionDep, user: QaUser, run_id: RecordId, body: Reanalyse) -> list:
    """Re-analyse the stored raw steps with another method or threshold: a new version."""
    stored = calibrations.reanalyse(session, run_id, body.method, body.threshold, user.username)
    session.commit()
    return stored


@router.get("/calibrations/{calibration_id}", response_model=CalibrationDetail,
            responses={404: {"model": Message}})
def read_calibration(session: SessionDep, _reader: Reader, calibration_id: RecordId):
    return calibrations.get_calibration(session, calibration_id)


@router.post("/calibrations/{calibration_id}/reviews", response_model=ReviewPublic,
             status_code=status.HTTP_201_CREATED, responses={
                 404: {"model": Message},
                 409: {"model": Message, "description": "Already in that state."}})
def create_review(session: SessionDep, user: QaUser, calibration_id: RecordId,
                  body: ReviewCreate):
    """Approve or reject a calibration as the logged-in reviewer; the decision is appended,
    never overwritten."""
    event = calibrations.review(session, calibration_id, body.state, user.username,
                                body.comment)
    session.commit()
    return event
