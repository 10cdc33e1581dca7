"""The /v1 alarm routes: active alarms, journal, EEMUA 191 KPIs, operator actions, calibration.

Each handler translates HTTP to one domain call (``service.alarms``)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Annotated

from fastapi import APIRouter, Query
from pydantic import AwareDatetime

from core.clock import to_us
from service.alarms import actions
from service.alarms.calibration import calibrate
from service.alarms.queries import (
    calibration_public,
    current_calibration,
    get_alarm,
    journal,
    kpis,
    list_alarms,
)
from service.api.deps import AdminActor, OperateActor, ReadScope, SessionDep
from service.api.params import PathId, QueryId, time_window
from service.schemas import (
    AckIn,
    AlarmPublic,
    CalibrationIn,
    CalibrationPublic,
    JournalEntryPublic,
    KpisPublic,
    ServiceIn,
    ShelveIn,
)

router = APIRouter(prefix="/v1", tags=["alarms"])

Start = Annotated[AwareDatetime | None, Query(description="From; end − 24 h if absent")]
End = Annotated[AwareDatetime | None, Query(description="To; now if absent")]
Rule = Annotated[str, "rule name"]


def _window(start: datetime | None, end: datetime | None) -> tuple[int, int]:
    return time_window(start, end, timedelta(hours=24))


@router.get("/alarms", dependencies=[ReadScope])
def alarms_list(session: SessionDep, feeder_id: QueryId = None,
                priority: str | None = None, state: str | None = None,
                include_normal: bool = False) -> list[AlarmPublic]:
    """Alarms not in the normal state (all of them with ``include_normal``)."""
    return list_alarms(session, feeder_id, priority, state, include_normal)


@router.get("/alarms/journal", dependencies=[ReadScope])
def alarms_journal(session: SessionDep, feeder_id: QueryId = None, rule: str | None = None,
                   start: Start = None, end: End = None,
                   limit: Annotated[int, Query(ge=1, le=10_000)] = 1000
                   ) -> list[JournalEntryPublic]:
    """The append-only journal in recording order: every transition and operator action."""
    start_us, end_us = _window(start, end)
    return journal(session, start_us, end_us, feeder_id, rule, limit)


@router.get("/alarms/kpis", dependencies=[ReadScope])
def alarms_kpis(session: SessionDep, start: Start = None, end: End = None) -> KpisPublic:
    """EEMUA 191 figures over the window: alarm rate, floods, chattering, standing alarms."""
    return kpis(session, *_window(start, end))


@router.post("/alarms/{feeder_id}/{rule}/acknowledge")
def alarm_acknowledge(feeder_id: PathId, rule: Rule, session: SessionDep, actor: OperateActor,
                      body: AckIn | None = None) -> AlarmPublic:
    actions.acknowledge(session, feeder_id, rule, actor, body.comment if body else "")
    session.commit()
    return get_alarm(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/shelve")
def alarm_shelve(feeder_id: PathId, rule: Rule, body: ShelveIn, session: SessionDep,
                 actor: OperateActor) -> AlarmPublic:
    actions.shelve(session, feeder_id, rule, actor, body.reason, body.duration_s)
    session.commit()
    return get_alarm(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/unshelve")
def alarm_unshelve(feeder_id: PathId, rule: Rule, session: SessionDep,
                   actor: OperateActor) -> AlarmPublic:
    actions.unshelve(session, feeder_id, rule, actor)
    session.commit()
    return get_alarm(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/out-of-service")
def alarm_out_of_service(feeder_id: PathId, rule: Rule, session: SessionDep, actor: AdminActor,
                         body: ServiceIn | None = None) -> AlarmPublic:
    actions.set_in_service(session, feeder_id, rule, actor, False, body.reason if body else "")
    session.commit()
    return get_alarm(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/in-service")
def alarm_in_service(feeder_id: PathId, rule: Rule, session: SessionDep, actor: AdminActor,
                     body: ServiceIn | None = None) -> AlarmPublic:
    actions.set_in_service(session, feeder_id, rule, actor, True, body.reason if body else "")
    session.commit()
    return get_alarm(session, feeder_id, rule)


@router.post("/feeders/{feeder_id}/calibration", status_code=201)
def calibration_create(feeder_id: PathId, session: SessionDep, actor: AdminActor,
                       body: CalibrationIn | None = None) -> CalibrationPublic:
    """Calibrate the model against measured torque over a healthy window (default: the last
    10 minutes): k = median of measured / model torque per bucket, with its spread."""
    body = body or CalibrationIn()
    end = body.end or datetime.now(UTC)
    start = body.start or end - timedelta(minutes=10)
    row = calibrate(session, feeder_id, to_us(start), to_us(end),
                    max(1, round(body.bucket_s * 1e6)), actor)
    session.commit()
    return calibration_public(row)


@router.get("/feeders/{feeder_id}/calibration", dependencies=[ReadScope])
def calibration_get(feeder_id: PathId, session: SessionDep) -> CalibrationPublic:
    return current_calibration(session, feeder_id)
