"""The production export: calibration review events after a cursor, as JSON or CSV."""
from __future__ import annotations

import csv
import io

from fastapi import APIRouter, Query, Request
from fastapi.responses import PlainTextResponse

from app.deps import ExportReader, SessionDep
from app.schemas import ExportPage, Message
from app.services import export

router = APIRouter(prefix="/export", tags=["export"])


def _csv(records: list[dict]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=export.FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    return buffer.getvalue()


@router.get("/calibrations", response_model=ExportPage, responses={
    200: {"description": "JSON page, or CSV (format=csv or Accept: text/csv) with the next "
          "cursor in the X-Next-Cursor header.", "content": {"text/csv": {}}},
    422: {"model": Message, "description": "Malformed cursor or limit."}})
def export_calibrations(session: SessionDep, reader: ExportReader, request: Request,
                        since: str | None = Query(None, description="next_cursor of the "
                                                  "previous page; omit to start."),
                        limit: int = Query(100, ge=1, le=export.MAX_PAGE),
                        format: str | None = Query(None, pattern="^(json|csv)$")):
    """QA decisions on calibrations in the order they were made (docs/export.md)."""
    records, next_cursor = export.page(session, since, limit, actor=reader.actor)
    session.commit()  # the audit event of this pull
    if format == "csv" or (format is None and "text/csv" in request.headers.get("accept", "")):
        return PlainTextResponse(_csv(records), media_type="text/csv",
                                 headers={"X-Next-Cursor": next_cursor})
    return ExportPage(records=records, next_cursor=next_cursor)


@router.get("/unit-calibrations", response_model=ExportPage, responses={
    422: {"model": Message, "description": "Malformed cursor or limit."}})
def export_unit_calibrations(session: SessionDep, reader: ExportReader,
                             since: str | None = Query(None, description="next_cursor of the "
                                                       "previous page; omit to start."),
                             limit: int = Query(100, ge=1, le=export.MAX_PAGE)):
    """QA decisions on unit calibrations, each with the whole model (docs/export.md)."""
    records, next_cursor = export.unit_page(session, since, limit, actor=reader.actor)
    session.commit()
    return ExportPage(records=records, next_cursor=next_cursor)
