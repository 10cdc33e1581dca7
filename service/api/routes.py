"""The /v1 routes: feedstocks, feeders, readings, predictions, the stateless model, status."""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from pydantic import AwareDatetime
from starlette.concurrency import run_in_threadpool

from core.clock import now_us, to_us
from model.scene_io import SceneIn
from service.api.deps import (
    AdminScope,
    IngestScope,
    JSONBytes,
    ReadScope,
    SessionDep,
    State,
)
from service.api.docs import message
from service.api.params import Align, PathId, bucket_us, bucketing, query_time, time_window
from service.api.readings_body import BODY_SCHEMA, readings_body
from service.feeders import (
    assign_feedstock,
    assignment_public,
    assignments,
    create_feeder,
    create_feedstock,
    delete_feeder,
    delete_feedstock,
    feeder_public,
    feedstock_public,
    get_feeder,
    get_feedstock,
    list_feeders,
    list_feedstocks,
    update_feeder,
    update_feedstock,
)
from service.modelling import evaluate_scene
from service.predictions import predict, prediction_history
from service.readings import ingest_public, query_readings
from service.runtime import Runtime
from service.schemas import (
    AssignmentCreate,
    AssignmentPublic,
    FeederCreate,
    FeederPublic,
    FeederStatusPublic,
    FeederUpdate,
    FeedstockCreate,
    FeedstockPublic,
    FeedstockUpdate,
    IngestPublic,
    ModelResultPublic,
    PredictionHistoryPublic,
    PredictionPublic,
    ReadingsPublic,
)

router = APIRouter(prefix="/v1")

CONFLICT = message(409, "A name already taken, or a state that forbids this")
NOT_FOUND = message(404, "A feedstock it names is not there")
MISSING = message(409, "An input is missing (a feedstock, a reactor_pressure_pa reading): the "
                  "message says which")

HISTORY_MAX_BUCKETS = 10_000
"""Most buckets of a prediction history (each may evaluate the model for its feedstock)"""

Start = Annotated[AwareDatetime | None, Query(description="From (inclusive); end − 1 h if absent")]
End = Annotated[AwareDatetime | None, Query(description="To (exclusive); now if absent")]
At = Annotated[AwareDatetime | None, Query(description="When; now if absent")]

# --------------------------------------------------------------------------- feedstocks


@router.get("/feedstocks", dependencies=[ReadScope], tags=["feedstocks"])
def feedstocks_list(session: SessionDep) -> list[FeedstockPublic]:
    return [feedstock_public(r) for r in list_feedstocks(session)]


@router.post("/feedstocks", status_code=201, dependencies=[AdminScope], tags=["feedstocks"],
             responses=CONFLICT)
def feedstocks_create(body: FeedstockCreate, session: SessionDep) -> FeedstockPublic:
    row = create_feedstock(session, body)
    session.commit()
    return feedstock_public(row)


@router.get("/feedstocks/{feedstock_id}", dependencies=[ReadScope], tags=["feedstocks"])
def feedstocks_get(feedstock_id: PathId, session: SessionDep) -> FeedstockPublic:
    return feedstock_public(get_feedstock(session, feedstock_id))


@router.patch("/feedstocks/{feedstock_id}", dependencies=[AdminScope], tags=["feedstocks"],
              responses=CONFLICT)
def feedstocks_update(feedstock_id: PathId, body: FeedstockUpdate,
                      session: SessionDep) -> FeedstockPublic:
    row = update_feedstock(session, feedstock_id, body)
    session.commit()
    return feedstock_public(row)


@router.delete("/feedstocks/{feedstock_id}", status_code=204, dependencies=[AdminScope],
               tags=["feedstocks"], responses=CONFLICT)
def feedstocks_delete(feedstock_id: PathId, session: SessionDep) -> Response:
    delete_feedstock(session, feedstock_id)
    session.commit()
    return Response(status_code=204)


# ------------------------------------------------------------------------------ feeders


@router.get("/feeders", dependencies=[ReadScope], tags=["feeders"])
def feeders_list(session: SessionDep) -> list[FeederPublic]:
    return [feeder_public(session, r) for r in list_feeders(session)]


@router.post("/feeders", status_code=201, dependencies=[AdminScope], tags=["feeders"],
             responses={**CONFLICT, **NOT_FOUND})
def feeders_create(body: FeederCreate, session: SessionDep, state: State) -> FeederPublic:
    row = create_feeder(session, body, state.adapter_policy)
    session.commit()
    return feeder_public(session, row)


@router.get("/feeders/{feeder_id}", dependencies=[ReadScope], tags=["feeders"])
def feeders_get(feeder_id: PathId, session: SessionDep) -> FeederPublic:
    return feeder_public(session, get_feeder(session, feeder_id))


@router.patch("/feeders/{feeder_id}", dependencies=[AdminScope], tags=["feeders"],
              responses=CONFLICT)
def feeders_update(feeder_id: PathId, body: FeederUpdate, session: SessionDep,
                   state: State) -> FeederPublic:
    row = update_feeder(session, feeder_id, body, state.adapter_policy)
    session.commit()
    return feeder_public(session, row)


@router.delete("/feeders/{feeder_id}", status_code=204, dependencies=[AdminScope],
               tags=["feeders"])
def feeders_delete(feeder_id: PathId, session: SessionDep) -> Response:
    delete_feeder(session, feeder_id)
    session.commit()
    return Response(status_code=204)


@router.post("/feeders/{feeder_id}/feedstock", status_code=201, dependencies=[AdminScope],
             tags=["feeders"])
def feeders_assign(feeder_id: PathId, body: AssignmentCreate,
                   session: SessionDep) -> AssignmentPublic:
    start = to_us(body.at) if body.at else now_us()
    row = assign_feedstock(session, feeder_id, body.feedstock_id, start, body.note)
    session.commit()
    return assignment_public(row)


@router.get("/feeders/{feeder_id}/feedstock/history", dependencies=[ReadScope],
            tags=["feeders"])
def feeders_feedstock_history(feeder_id: PathId, session: SessionDep) -> list[AssignmentPublic]:
    get_feeder(session, feeder_id)
    return [assignment_public(r) for r in assignments(session, feeder_id)]


# ----------------------------------------------------------------------------- readings


@router.post("/readings", dependencies=[IngestScope], tags=["readings"],
             openapi_extra=BODY_SCHEMA)
async def readings_ingest(request: Request, state: State) -> IngestPublic:
    """Store a batch of up to 10,000 readings atomically (one bad reading: nothing stored, every
    bad one named). Stored readings are never changed: a re-send with the same value is a
    duplicate (a harmless retry); with another value it is a conflict, listed with the value
    that stands. A stored value cannot be corrected through the API (the alarms and their
    journal were judged on it): send a corrected measurement under its own time."""
    items = readings_body(await request.body(), request.headers.get("content-type"))
    result = await run_in_threadpool(state.pipeline.ingest, items, "body.readings")
    return ingest_public(result)


def _window(start: datetime | None, end: datetime | None) -> tuple[int, int]:
    return time_window(start, end, timedelta(hours=1))


@router.get("/feeders/{feeder_id}/readings", dependencies=[ReadScope], tags=["readings"])
def readings_query(
    feeder_id: PathId, session: SessionDep,
    channel: Annotated[str, Query(description="Channel name, e.g. screw_torque_nm")],
    start: Start = None, end: End = None,
    bucket: Annotated[str | None, Query(description="Downsample: 500ms, 10s, 5m, 1h")] = None,
    limit: Annotated[int, Query(ge=1, le=100_000, description="Most raw points")] = 10_000,
    align: Align = None,
) -> ReadingsPublic:
    """Raw readings, or min/max/mean/count per bucket computed in the database (from exact
    rollups where they fit)."""
    start_us, end_us = _window(start, end)
    width_us, anchor = bucketing(bucket, align, start_us, end_us)
    return query_readings(session, feeder_id, channel, start_us, end_us, width_us, limit, anchor)


# -------------------------------------------------------------------------- predictions


@router.get("/feeders/{feeder_id}/prediction", dependencies=[ReadScope], tags=["model"],
            responses=MISSING, response_model=PredictionPublic)
async def prediction_now(feeder_id: PathId, state: State, at: At = None) -> Response:
    """The model for the feeder's feedstock and latest reactor pressure at ``at``."""
    moment = query_time(at, "at")
    if moment is None:
        answer = await state.reads.prediction(feeder_id)
    else:
        answer = await run_in_threadpool(_predict_at, state, feeder_id, to_us(moment))
    return JSONBytes(answer.model_dump_json())


def _predict_at(state: Runtime, feeder_id: int, at_us: int) -> PredictionPublic:
    with state.sessions() as session:
        return predict(session, feeder_id, at_us).public()


@router.get("/feeders/{feeder_id}/prediction/history", dependencies=[ReadScope],
            tags=["model"])
def prediction_history_get(
    feeder_id: PathId, session: SessionDep, start: Start = None, end: End = None,
    bucket: Annotated[str, Query(description="Bucket width: 10s, 1m, 1h")] = "1m",
) -> PredictionHistoryPublic:
    """Measured against predicted screw torque, bucket by bucket."""
    start_us, end_us = _window(start, end)
    width_us = bucket_us(bucket, end_us - start_us, max_buckets=HISTORY_MAX_BUCKETS)
    return prediction_history(session, feeder_id, start_us, end_us, width_us)


@router.post("/model/evaluate", dependencies=[ReadScope], tags=["model"])
def model_evaluate(body: SceneIn) -> ModelResultPublic:
    """Evaluate any scene (stateless); same JSON as ``plugwatch predict``."""
    return evaluate_scene(body)


@router.get("/feeders/{feeder_id}/status", dependencies=[ReadScope], tags=["feeders"],
            response_model=FeederStatusPublic)
async def feeders_status(feeder_id: PathId, state: State) -> Response:
    """Latest value and age of every channel, and the current prediction, in one call."""
    return JSONBytes((await state.reads.status(feeder_id)).model_dump_json())
