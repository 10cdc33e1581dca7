"""Path and query parameters shared by the routers: bounded row ids and time windows."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Annotated

from fastapi import Path, Query

from core.clock import to_us
from service.errors import FieldProblem, InvalidInputError
from service.schemas import MAX_ID

PathId = Annotated[int, Path(ge=1, le=MAX_ID, description="Row id")]
QueryId = Annotated[int | None, Query(ge=1, le=MAX_ID)]


def time_window(start: datetime | None, end: datetime | None,
                default_span: timedelta) -> tuple[int, int]:
    """[start, end) in µs: end defaults to now, start to end − ``default_span``."""
    end = end or datetime.now(UTC)
    start = start or end - default_span
    if start >= end:
        raise InvalidInputError([FieldProblem("query.start", "must be before end")])
    return to_us(start), to_us(end)
