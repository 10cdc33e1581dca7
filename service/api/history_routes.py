"""The history routes: readings out as CSV (``service/history/export.py``)."""

from __future__ import annotations

from datetime import timedelta
from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse
from pydantic import AwareDatetime

from service.api.deps import ReadScope, SessionDep, State
from service.api.params import EXPORT_MAX_BUCKETS, Align, PathId, bucketing, time_window
from service.history.export import readings_export

router = APIRouter(prefix="/v1")

CSV_EXAMPLE = ("time,channel,unit,value,source\n"
               "2026-01-01T00:00:00.000000Z,screw_torque_nm,N·m,341.5,can\n")


@router.get("/feeders/{feeder_id}/readings/export", dependencies=[ReadScope],
            tags=["readings"], response_class=StreamingResponse,
            responses={200: {"content": {"text/csv": {"example": CSV_EXAMPLE}},
                             "description": "CSV with a header row; streamed"}})
def readings_export_csv(
    feeder_id: PathId, session: SessionDep, state: State,
    channel: Annotated[list[str] | None, Query(description="Channel names (repeat); all if "
                                               "absent")] = None,
    start: Annotated[AwareDatetime | None, Query(description="From (inclusive); end − 1 h if "
                                                 "absent")] = None,
    end: Annotated[AwareDatetime | None, Query(description="To (exclusive); now if absent")] = None,
    bucket: Annotated[str | None, Query(description="min/max/mean/count per bucket: 1s, 1m, "
                                        "1h; raw readings if absent")] = None,
    format: Annotated[Literal["csv"], Query(description="Only csv")] = "csv",
    align: Align = None,
) -> StreamingResponse:
    """A feeder's readings (or buckets) over a window as CSV, streamed in constant memory."""
    start_us, end_us = time_window(start, end, timedelta(hours=1))
    width_us, anchor = bucketing(bucket, align, start_us, end_us, EXPORT_MAX_BUCKETS)
    body = readings_export(session, state.engine, feeder_id, channel or [], start_us, end_us,
                           width_us, align=anchor)
    return StreamingResponse(body, media_type="text/csv; charset=utf-8", headers={
        "content-disposition": f'attachment; filename="feeder-{feeder_id}-readings.csv"'})
