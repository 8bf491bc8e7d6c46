"""Path and query parameters shared by the API routes, bounded to what the database stores:
ids are 32-bit integer columns on PostgreSQL, so a larger number is refused with a 422 that
says so instead of failing in the database."""
from __future__ import annotations

from typing import Annotated

from fastapi import Path, Query

INT32_MAX = 2**31 - 1

RecordId = Annotated[int, Path(ge=1, le=INT32_MAX, description="A stored record's id.")]
StepIndex = Annotated[int, Path(ge=0, le=INT32_MAX, description="The step's index in its run.")]
Offset = Annotated[int, Query(ge=0, le=INT32_MAX, description="Rows to skip.")]
