"""The /v1 alarm routes: active alarms, the journal (paged), comments, EEMUA 191 KPIs, operator
actions, the calibration and the learned band.

Each handler translates HTTP to one domain call (``service.alarms``)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, Response
from pydantic import AwareDatetime

from core.clock import to_us
from service.alarms import actions, bands
from service.alarms.calibration import calibrate
from service.alarms.queries import (
    calibration_public,
    comments,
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
    AlarmCategory,
    AlarmPriority,
    AlarmPublic,
    AlarmState,
    BandActionIn,
    BandHistoryEntryPublic,
    BandOverrideIn,
    BandPublic,
    CalibrationIn,
    CalibrationPublic,
    CommentIn,
    JournalEntryPublic,
    KpisPublic,
    ServiceIn,
    ShelveIn,
)

router = APIRouter(prefix="/v1", tags=["alarms"])

Start = Annotated[AwareDatetime | None, Query(description="From; end − 24 h if absent")]
End = Annotated[AwareDatetime | None, Query(description="To; now if absent")]
Rule = Annotated[str, "rule name"]
BandAction = Literal["freeze", "unfreeze", "reset"]
NEXT_CURSOR = "X-Next-Cursor"


def _window(start: datetime | None, end: datetime | None) -> tuple[int, int]:
    return time_window(start, end, timedelta(hours=24))


@router.get("/alarms", dependencies=[ReadScope])
def alarms_list(session: SessionDep, feeder_id: QueryId = None,
                priority: AlarmPriority | None = None, state: AlarmState | None = None,
                category: AlarmCategory | None = None,
                include_normal: bool = False) -> list[AlarmPublic]:
    """Alarms not in the normal state (all of them with ``include_normal``); an unknown feeder
    is a 422."""
    return list_alarms(session, feeder_id, priority, state, include_normal, category)


@router.get("/alarms/journal", dependencies=[ReadScope],
            responses={200: {"headers": {NEXT_CURSOR: {
                "description": "Cursor of the next page (absent on the last)"},
                "Link": {"description": 'rel="next": the next page\'s URL'}}}})
def alarms_journal(request: Request, response: Response, session: SessionDep,
                   feeder_id: QueryId = None, rule: str | None = None,
                   priority: AlarmPriority | None = None, category: AlarmCategory | None = None,
                   start: Start = None, end: End = None,
                   cursor: Annotated[str | None, Query(description="From the previous page's "
                                                       f"{NEXT_CURSOR}")] = None,
                   limit: Annotated[int, Query(ge=1, le=10_000)] = 1000
                   ) -> list[JournalEntryPublic]:
    """The append-only journal in recording order (causal: an entry never precedes its cause),
    paged: while there is more, the response carries the next page's cursor in
    ``X-Next-Cursor`` and its URL in ``Link``. Unknown rules and feeders are a 422."""
    start_us, end_us = _window(start, end)
    page = journal(session, start_us, end_us, feeder_id, rule, limit, cursor, priority, category)
    if page.next_cursor is not None:
        response.headers[NEXT_CURSOR] = page.next_cursor
        following = request.url.include_query_params(cursor=page.next_cursor)
        response.headers["Link"] = f'<{following}>; rel="next"'
    return page.entries


@router.get("/alarms/kpis", dependencies=[ReadScope])
def alarms_kpis(session: SessionDep, start: Start = None, end: End = None) -> KpisPublic:
    """EEMUA 191 figures over the window: alarm rate, floods, chattering, standing alarms."""
    return kpis(session, *_window(start, end))


@router.post("/alarms/{feeder_id}/{rule}/acknowledge")
def alarm_acknowledge(feeder_id: PathId, rule: Rule, session: SessionDep, actor: OperateActor,
                      body: AckIn | None = None) -> AlarmPublic:
    """Acknowledge; a comment given is recorded as a separate comment."""
    actions.acknowledge(session, feeder_id, rule, actor, body.comment if body else "")
    session.commit()
    return get_alarm(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/comments", status_code=201)
def alarm_comment(feeder_id: PathId, rule: Rule, body: CommentIn, session: SessionDep,
                  actor: OperateActor) -> JournalEntryPublic:
    """A note on the alarm (any state); it neither acknowledges nor changes anything."""
    entry = actions.comment(session, feeder_id, rule, actor, body.text)
    session.commit()
    return entry


@router.get("/alarms/{feeder_id}/{rule}/comments", dependencies=[ReadScope])
def alarm_comments(feeder_id: PathId, rule: Rule,
                   session: SessionDep) -> list[JournalEntryPublic]:
    return comments(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/shelve")
def alarm_shelve(feeder_id: PathId, rule: Rule, body: ShelveIn, session: SessionDep,
                 actor: OperateActor) -> AlarmPublic:
    """Shelve for ``duration_s``, or ``one_shot``: until the alarm next returns to normal."""
    actions.shelve(session, feeder_id, rule, actor, body.reason, body.duration_s,
                   body.one_shot)
    session.commit()
    return get_alarm(session, feeder_id, rule)


@router.post("/alarms/{feeder_id}/{rule}/unshelve")
def alarm_unshelve(feeder_id: PathId, rule: Rule, session: SessionDep,
                   actor: OperateActor) -> AlarmPublic:
    """Unshelve: an active alarm annunciates again, unacknowledged; an inactive one is normal."""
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
    10 minutes): k = median of measured / model torque per bucket, with its spread. It holds
    from the window's end, in event time."""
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


@router.get("/feeders/{feeder_id}/band", dependencies=[ReadScope])
def band_get(feeder_id: PathId, session: SessionDep) -> BandPublic:
    """The expected-torque band in force and how it was learned (window, samples, quantiles)."""
    return bands.current_band(session, feeder_id)


@router.get("/feeders/{feeder_id}/band/history", dependencies=[ReadScope])
def band_history(feeder_id: PathId, session: SessionDep, start: Start = None,
                 end: End = None) -> list[BandHistoryEntryPublic]:
    """The bands that held over the window (event time), with how each was learned."""
    return bands.band_history(session, feeder_id, *_window(start, end))


@router.post("/feeders/{feeder_id}/band/{action}")
def band_action(feeder_id: PathId, action: BandAction, session: SessionDep, actor: AdminActor,
                body: BandActionIn | None = None) -> BandPublic:
    """``freeze``: stop learning, the band stays as it is; ``unfreeze``: learn again;
    ``reset``: forget what was learned, provisional again."""
    band = bands.act(session, feeder_id, actor, action, body.reason if body else "")
    session.commit()
    return band


@router.put("/feeders/{feeder_id}/band/override")
def band_override(feeder_id: PathId, body: BandOverrideIn, session: SessionDep,
                  actor: AdminActor) -> BandPublic:
    """Set the band by hand, relative to the expected torque, until the override is cleared."""
    band = bands.override(session, feeder_id, actor, (body.lower_ratio, body.upper_ratio),
                          body.reason)
    session.commit()
    return band


@router.delete("/feeders/{feeder_id}/band/override")
def band_override_clear(feeder_id: PathId, session: SessionDep, actor: AdminActor,
                        body: BandActionIn | None = None) -> BandPublic:
    band = bands.override(session, feeder_id, actor, None, body.reason if body else "")
    session.commit()
    return band
