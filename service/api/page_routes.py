"""The routes the control-room page reads through: the plant overview in one call, a feeder's
trend in one call, and the live event stream (docs/architecture.md).

Each handler translates HTTP to one domain call (:mod:`service.overview`,
:mod:`service.trend`, :mod:`service.events`).
"""

from __future__ import annotations

from datetime import timedelta
from typing import Annotated

from fastapi import APIRouter, Query
from pydantic import AwareDatetime

from core.clock import now_us
from service.api.deps import ReadScope, SessionDep
from service.api.params import PathId, time_window
from service.overview import overview
from service.schemas import OverviewPublic, TrendPublic
from service.trend import trend

router = APIRouter(prefix="/v1", dependencies=[ReadScope])


@router.get("/overview", tags=["page"])
def plant_overview(session: SessionDep) -> OverviewPublic:
    """Every feeder at a glance: latest torque, reactor pressure and screw speed with their
    ages, the calibrated expected torque and band in force, torque-inferred plug pressure
    against its limit, the absolute torque limits, staleness, and the annunciated alarms
    (counts by priority, the worst one)."""
    return overview(session, now_us())


@router.get("/feeders/{feeder_id}/trend", tags=["page"])
def feeder_trend(
    feeder_id: PathId, session: SessionDep,
    start: Annotated[AwareDatetime | None, Query(description="From (inclusive, floored to the "
                                                 "bucket grid); end − 1 h if absent; at most "
                                                 "30 days before end")] = None,
    end: Annotated[AwareDatetime | None, Query(description="To (exclusive); now if "
                                               "absent")] = None,
    points: Annotated[int, Query(ge=10, le=5000, description="The chart's width in pixels: "
                                 "at most this many buckets")] = 1000,
) -> TrendPublic:
    """A feeder's trend in one call, columnar for uPlot: torque mean / min / max, reactor
    pressure and screw speed per bucket, the calibrated expected torque and the band in force
    then, torque-inferred against predicted plug pressure, the absolute limits, and the alarm
    journal of the window. The resolution (`bucket_s`) is the finest stored one giving at most
    `points` buckets: raw readings for a short window, a rollup level for a long one (the CSV
    of the same window: `/v1/feeders/{id}/readings/export` with start, end and bucket)."""
    start_us, end_us = time_window(start, end, timedelta(hours=1))
    return trend(session, feeder_id, start_us, end_us, points)
