"""The routes the control-room page reads through: the plant overview in one call, a feeder's
trend in one call, and the live event stream (docs/architecture.md).

Each handler translates HTTP to one domain call (:mod:`service.overview`,
:mod:`service.trend`, :mod:`service.events`).
"""

from __future__ import annotations

import asyncio
from datetime import timedelta
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import StreamingResponse
from pydantic import AwareDatetime
from starlette.concurrency import run_in_threadpool

from core.clock import now_us
from core.limits import MAX_ID
from service import events, sessions
from service.alarms.queries import check_filters
from service.api.deps import ReadScope, SessionDep, State
from service.api.params import PathId, time_window
from service.auth import ApiKey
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


EVENTS_EXAMPLE = ("retry: 2000\n\nid: 1765775000000001\nevent: reading\ndata: {\"feeder_id\":1,"
                  "\"time\":\"2026-12-15T04:00:00Z\",\"channels\":{\"screw_torque_nm\":341.5}}"
                  "\n\n: ping\n\n")


@router.get("/events", tags=["page"], response_class=StreamingResponse, responses={
    200: {"content": {"text/event-stream": {"example": EVENTS_EXAMPLE}},
          "description": "Server-sent events, until the client goes away"}})
async def event_stream(
    request: Request, state: State,
    feeder_id: Annotated[list[Annotated[int, Query(ge=1, le=MAX_ID)]] | None, Query(
        description="Only these feeders' events (repeat); every feeder's if absent")] = None,
    last_event_id: Annotated[str | None, Header(
        alias="last-event-id", max_length=40, description="The id of the last event received "
        "(browsers send it when they reconnect): the events after it are replayed")] = None,
    duration_s: Annotated[float | None, Query(gt=0, le=86400, description="End the stream "
                                              "after this long (scripts, tests) [s]; the "
                                              "page leaves it out")] = None,
) -> StreamingResponse:
    """Live events as server-sent events, each with a strictly increasing integer `id`:
    `reading` (`{feeder_id, time, channels: {name: value}}`: the latest committed value per
    channel, at most 4 events per second per feeder), `alarm` (a `JournalEntryPublic`: a
    committed alarm transition or operator action), `reset` (the `Last-Event-ID` sent is older
    than the server's buffer, or from another process: refetch what you show), and a `: ping`
    comment every 15 s. Reconnecting with `Last-Event-ID` replays the buffered events after
    it: no gap, no duplicate. A client that falls 2000 events behind is dropped (and
    reconnects). The hub is per process (docs/architecture.md)."""
    if feeder_id:
        await run_in_threadpool(_check_feeders, state, feeder_id)
    key: ApiKey = request.state.api_key
    web: sessions.WebSession | None = getattr(request.state, "web_session", None)

    async def valid() -> bool:
        return await run_in_threadpool(_still_valid, state, key.id, web.id if web else None)

    hub = state.hub
    subscriber = hub.subscribe(asyncio.get_running_loop(), feeder_id, last_event_id)
    return StreamingResponse(events.stream(hub, subscriber, valid, duration_s,
                                           state.settings.events_ping_s),
                             media_type="text/event-stream", headers={
                                 "cache-control": "no-cache", "x-accel-buffering": "no"})


def _check_feeders(state: State, feeder_ids: list[int]) -> None:
    with state.sessions() as session:
        for fid in feeder_ids:
            check_filters(session, feeder_id=fid)


def _still_valid(state: State, key_id: int, session_id: int | None) -> bool:
    with state.sessions() as session:
        return sessions.still_valid(session, key_id, session_id)
