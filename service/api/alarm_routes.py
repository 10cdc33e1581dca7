"""The /v1 alarm routes: active alarms, journal, EEMUA 191 KPIs, operator actions, calibration."""

from __future__ import annotations

from collections import Counter
from datetime import UTC, datetime, timedelta
from typing import Annotated, Any

from fastapi import APIRouter, Query
from pydantic import AwareDatetime, BaseModel, ConfigDict, Field
from sqlalchemy import select

from core.clock import iso_z, to_us
from service.alarms import actions, lifecycle
from service.alarms.calibration import calibrate
from service.alarms.engine import latest_calibration
from service.alarms.rules import DEFAULT_RULES
from service.api.deps import AdminActor, ReadActor, ReadScope, SessionDep
from service.api.params import PathId, QueryId, time_window
from service.errors import NotFoundError
from service.feeders import get_feeder
from service.tables import AlarmRow, CalibrationRow, JournalRow

router = APIRouter(prefix="/v1", tags=["alarms"])

FLOOD_PER_10_MIN = 10
"""EEMUA 191: more than 10 alarms in 10 minutes is a flood"""


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class AckIn(_In):
    comment: str = Field("", max_length=2000)


class ShelveIn(_In):
    reason: str = Field(min_length=1, max_length=2000, description="Why it is shelved")
    duration_s: float = Field(gt=0, le=7 * 86400, description="How long [s] (≤ 7 days)")


class ServiceIn(_In):
    reason: str = Field("", max_length=2000)


class CalibrationIn(_In):
    start: AwareDatetime | None = Field(None, description="Healthy window start; end − 10 min")
    end: AwareDatetime | None = Field(None, description="Healthy window end; now if absent")
    bucket_s: float = Field(10.0, gt=0, le=3600, description="Averaging bucket [s]")


def _iso(ts_us: int | None) -> str | None:
    return iso_z(ts_us) if ts_us is not None else None


def alarm_public(row: AlarmRow) -> dict[str, Any]:
    config = DEFAULT_RULES.get(row.rule)
    return {"feeder_id": row.feeder_id, "rule": row.rule,
            "title": config.title if config else row.rule,
            "category": config.category if config else None, "priority": row.priority,
            "state": row.state, "active": row.active, "value": row.value,
            "limit": row.limit_value, "message": row.message,
            "active_since": _iso(row.activated_us), "changed": _iso(row.changed_us),
            "acknowledged": _iso(row.acked_us), "shelved_until": _iso(row.shelved_until_us),
            "shelved_by": row.shelved_by, "shelve_reason": row.shelve_reason,
            "out_of_service": row.out_of_service}


@router.get("/alarms", dependencies=[ReadScope])
def alarms_list(session: SessionDep, feeder_id: QueryId = None,
                priority: str | None = None, state: str | None = None,
                include_normal: bool = False) -> list[dict[str, Any]]:
    """Alarms not in the normal state (all of them with ``include_normal``)."""
    query = select(AlarmRow).order_by(AlarmRow.feeder_id, AlarmRow.rule)
    if feeder_id is not None:
        query = query.where(AlarmRow.feeder_id == feeder_id)
    if priority is not None:
        query = query.where(AlarmRow.priority == priority)
    if state is not None:
        query = query.where(AlarmRow.state == state)
    elif not include_normal:
        query = query.where(AlarmRow.state != lifecycle.NORMAL)
    return [alarm_public(r) for r in session.scalars(query)]


Start = Annotated[AwareDatetime | None, Query(description="From; end − 24 h if absent")]
End = Annotated[AwareDatetime | None, Query(description="To; now if absent")]


def _window(start: datetime | None, end: datetime | None) -> tuple[int, int]:
    return time_window(start, end, timedelta(hours=24))


@router.get("/alarms/journal", dependencies=[ReadScope])
def alarms_journal(session: SessionDep, feeder_id: QueryId = None, rule: str | None = None,
                   start: Start = None, end: End = None,
                   limit: Annotated[int, Query(ge=1, le=10_000)] = 1000) -> list[dict[str, Any]]:
    """The append-only journal in recording order: every transition and operator action."""
    start_us, end_us = _window(start, end)
    query = (select(JournalRow).where(JournalRow.event_us >= start_us,
                                      JournalRow.event_us <= end_us)
             .order_by(JournalRow.id).limit(limit))
    if feeder_id is not None:
        query = query.where(JournalRow.feeder_id == feeder_id)
    if rule is not None:
        query = query.where(JournalRow.rule == rule)
    return [{"id": j.id, "feeder_id": j.feeder_id, "rule": j.rule, "event": j.event,
             "state": j.state, "priority": j.priority, "value": j.value,
             "limit": j.limit_value, "actor": j.actor, "message": j.message,
             "time": _iso(j.event_us), "recorded": _iso(j.recorded_us)}
            for j in session.scalars(query)]


@router.get("/alarms/kpis", dependencies=[ReadScope])
def alarms_kpis(session: SessionDep, start: Start = None, end: End = None) -> dict[str, Any]:
    """EEMUA 191 figures over the window: alarm rate, floods, chattering, standing alarms."""
    start_us, end_us = _window(start, end)
    rows = session.execute(select(JournalRow.feeder_id, JournalRow.rule, JournalRow.event,
                                  JournalRow.event_us)
                           .where(JournalRow.event_us >= start_us,
                                  JournalRow.event_us <= end_us)).all()
    activations = [r for r in rows if r.event in ("activated", "re_alarm")]
    intervals = Counter((r.event_us - start_us) // 600_000_000 for r in activations)
    windows = max(1.0, (end_us - start_us) / 600e6)
    per_alarm = Counter((r.feeder_id, r.rule) for r in activations)
    chattering = {(r.feeder_id, r.rule) for r in rows if r.event == "chattering"}
    standing = session.scalars(select(AlarmRow).where(
        AlarmRow.state.in_(lifecycle.ANNUNCIATED))).all()
    return {
        "start": _iso(start_us), "end": _iso(end_us), "activations": len(activations),
        "alarms_per_10_min": len(activations) / windows,
        "peak_per_10_min": max(intervals.values(), default=0),
        "flood_intervals": sum(1 for n in intervals.values() if n > FLOOD_PER_10_MIN),
        "flood_threshold_per_10_min": FLOOD_PER_10_MIN,
        "standing_alarms": len(standing),
        "top": [{"feeder_id": f, "rule": r, "activations": n, "chattering": (f, r) in chattering}
                for (f, r), n in per_alarm.most_common(10)],
    }


Rule = Annotated[str, "rule name"]


@router.post("/alarms/{feeder_id}/{rule}/acknowledge")
def alarm_acknowledge(feeder_id: PathId, rule: Rule, session: SessionDep, actor: ReadActor,
                      body: AckIn | None = None) -> dict[str, Any]:
    actions.acknowledge(session, feeder_id, rule, actor, body.comment if body else "")
    return _commit_and_show(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/shelve")
def alarm_shelve(feeder_id: PathId, rule: Rule, body: ShelveIn, session: SessionDep,
                 actor: AdminActor) -> dict[str, Any]:
    actions.shelve(session, feeder_id, rule, actor, body.reason, body.duration_s)
    return _commit_and_show(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/unshelve")
def alarm_unshelve(feeder_id: PathId, rule: Rule, session: SessionDep,
                   actor: AdminActor) -> dict[str, Any]:
    actions.unshelve(session, feeder_id, rule, actor)
    return _commit_and_show(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/out-of-service")
def alarm_out_of_service(feeder_id: PathId, rule: Rule, session: SessionDep, actor: AdminActor,
                         body: ServiceIn | None = None) -> dict[str, Any]:
    actions.set_in_service(session, feeder_id, rule, actor, False, body.reason if body else "")
    return _commit_and_show(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/in-service")
def alarm_in_service(feeder_id: PathId, rule: Rule, session: SessionDep, actor: AdminActor,
                     body: ServiceIn | None = None) -> dict[str, Any]:
    actions.set_in_service(session, feeder_id, rule, actor, True, body.reason if body else "")
    return _commit_and_show(session, feeder_id, rule)


def _commit_and_show(session: SessionDep, feeder_id: int, rule: str) -> dict[str, Any]:
    session.commit()
    row = session.get(AlarmRow, (feeder_id, rule))
    if row is None:
        raise NotFoundError("alarm", f"{feeder_id}/{rule}")
    return alarm_public(row)


def calibration_public(row: CalibrationRow) -> dict[str, Any]:
    return {"feeder_id": row.feeder_id, "k": row.k, "spread": row.spread,
            "samples": row.samples, "start": _iso(row.start_us), "end": _iso(row.end_us),
            "accepted_by": row.accepted_by, "created": _iso(row.created_us)}


@router.post("/feeders/{feeder_id}/calibration", status_code=201)
def calibration_create(feeder_id: PathId, session: SessionDep, actor: AdminActor,
                       body: CalibrationIn | None = None) -> dict[str, Any]:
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
def calibration_get(feeder_id: PathId, session: SessionDep) -> dict[str, Any]:
    get_feeder(session, feeder_id)
    row = latest_calibration(session, feeder_id)
    if row is None:
        raise NotFoundError("calibration for feeder", feeder_id)
    return calibration_public(row)
