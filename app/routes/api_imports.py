"""Imports: a zip archive of a run directory (older captures, other tools) becomes a run."""
from __future__ import annotations

from fastapi import APIRouter, File, Form, UploadFile, status

from app.deps import OperatorUser, SessionDep
from app.schemas import Message, RunDetail, RunKind
from app.services import imports

router = APIRouter(prefix="/imports", tags=["imports"])


# The archive, plus room for the form's other fields and multipart framing.
MAX_UPLOAD_BYTES = imports.MAX_ARCHIVE_BYTES + 64 * 1024


@router.post("", response_model=RunDetail, status_code=status.HTTP_201_CREATED,
             max_body_size=MAX_UPLOAD_BYTES, responses={
    404: {"model": Message, "description": "Unknown station or profile."},
    409: {"model": Message, "description": "This run directory was already imported, or the "
          "station is revoked."},
    413: {"model": Message, "description": "The archive is larger than the limit."},
    422: {"model": Message, "description": "Not a confined zip of the run-directory layout; "
          "the message names the member, file and line."}})
def create_import(session: SessionDep, user: OperatorUser,
                  archive: UploadFile = File(description="A zip of run.json and the step "
                                             "files it names (docs/import.md)."),
                  station: str | None = Form(None, max_length=64, description="A known "
                                             "station; omitted: the pseudo-station 'import'."),
                  profile: str | None = Form(None, max_length=64, description="Overrides "
                                             "run.json's profile."),
                  orientation: str | None = Form(None, max_length=16, description="Overrides "
                                                 "run.json's orientation, e.g. '+z'."),
                  kind: RunKind = Form("calibration")):
    """Store a run directory as a completed run and analyse it, as for any completed run;
    nothing is stored when the archive is refused."""
    # One byte past the limit is enough to tell that the archive is too large.
    data = archive.file.read(imports.MAX_ARCHIVE_BYTES + 1)
    run = imports.import_archive(session, data, archive_name=archive.filename or "",
                                 actor=user.username, station_name=station,
                                 profile_name=profile, orientation=orientation, kind=kind)
    session.commit()
    return run
