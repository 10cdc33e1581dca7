"""What the control room reads about alarms: current states, the journal (paged), comments,
EEMUA 191 KPIs and the feeder's calibration — each as the Public model the API returns.

A filter naming a rule, a feeder or a cursor that does not exist is a 422 naming the query
parameter, never an empty answer.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from core.clock import from_us
from service.alarms import lifecycle
from service.alarms.engine import latest_calibration
from service.alarms.rules import RULESET
from service.errors import FieldProblem, InvalidInputError, NotFoundError
from service.feeders import get_feeder
from service.schemas import (
    AlarmPublic,
    CalibrationPublic,
    JournalEntryPublic,
    KpisPublic,
    TopAlarm,
)
from service.tables import AlarmRow, CalibrationRow, FeederRow, JournalRow

FLOOD_PER_10_MIN = 10
"""EEMUA 191: more than 10 alarms in 10 minutes is a flood"""
TEN_MIN_US = 600_000_000
CURSOR_PREFIX = "j"


def _at(ts_us: int | None) -> object:
    return from_us(ts_us) if ts_us is not None else None


def check_filters(session: Session, feeder_id: int | None = None, rule: str | None = None,
                  category: str | None = None) -> list[str] | None:
    """Refuse filters that name nothing (422 naming the query parameter); the rules a category
    stands for (None: no category filter)."""
    problems = []
    if feeder_id is not None and session.get(FeederRow, feeder_id) is None:
        problems.append(FieldProblem("query.feeder_id", f"unknown feeder {feeder_id}"))
    if rule is not None and rule not in RULESET.rules:
        problems.append(FieldProblem("query.rule", f"unknown rule {rule!r}; known: "
                                     + ", ".join(RULESET.rules)))
    if problems:
        raise InvalidInputError(problems)
    if category is None:
        return None
    return [r.name for r in RULESET.rules.values() if r.category == category]


def alarm_public(row: AlarmRow) -> AlarmPublic:
    rule = RULESET.rules.get(row.rule)
    return AlarmPublic.model_validate({
        "feeder_id": row.feeder_id, "rule": row.rule,
        "title": rule.title if rule else row.rule,
        "category": rule.category if rule else None, "hazard": rule.hazard if rule else None,
        "priority": row.priority, "state": row.state, "active": row.active, "value": row.value,
        "limit": row.limit_value, "message": row.message,
        "active_since": _at(row.activated_us), "changed": _at(row.changed_us),
        "acknowledged": _at(row.acked_us), "shelved_until": _at(row.shelved_until_us),
        "shelved_by": row.shelved_by, "shelve_reason": row.shelve_reason,
        "shelve_one_shot": row.shelve_one_shot, "out_of_service": row.out_of_service})


def list_alarms(session: Session, feeder_id: int | None = None, priority: str | None = None,
                state: str | None = None, include_normal: bool = False,
                category: str | None = None) -> list[AlarmPublic]:
    """Alarms not in the normal state (all of them with ``include_normal``)."""
    rules = check_filters(session, feeder_id, None, category)
    query = select(AlarmRow).order_by(AlarmRow.feeder_id, AlarmRow.rule)
    if feeder_id is not None:
        query = query.where(AlarmRow.feeder_id == feeder_id)
    if priority is not None:
        query = query.where(AlarmRow.priority == priority)
    if rules is not None:
        query = query.where(AlarmRow.rule.in_(rules))
    if state is not None:
        query = query.where(AlarmRow.state == state)
    elif not include_normal:
        query = query.where(AlarmRow.state != lifecycle.NORMAL)
    return [alarm_public(r) for r in session.scalars(query)]


def get_alarm(session: Session, feeder_id: int, rule: str) -> AlarmPublic:
    row = session.get(AlarmRow, (feeder_id, rule), populate_existing=True)
    if row is None:
        raise NotFoundError("alarm", f"{feeder_id}/{rule}")
    return alarm_public(row)


def journal_public(j: JournalRow) -> JournalEntryPublic:
    rule = RULESET.rules.get(j.rule)
    return JournalEntryPublic.model_validate({
        "id": j.id, "feeder_id": j.feeder_id, "rule": j.rule,
        "category": rule.category if rule else None, "event": j.event, "state": j.state,
        "priority": j.priority, "value": j.value, "limit": j.limit_value, "actor": j.actor,
        "message": j.message, "time": from_us(j.event_us), "recorded": from_us(j.recorded_us)})


@dataclass(frozen=True)
class JournalPage:
    entries: list[JournalEntryPublic]
    next_cursor: str | None
    """Pass as ``cursor`` for the next page (None: this is the last)"""


def _after_id(cursor: str | None) -> int:
    if cursor is None:
        return 0
    digits = cursor.removeprefix(CURSOR_PREFIX)
    if not cursor.startswith(CURSOR_PREFIX) or not digits.isdigit():
        raise InvalidInputError([FieldProblem("query.cursor", f"{cursor!r} is not a journal "
                                              "cursor; pass the X-Next-Cursor of a page")])
    return int(digits)


def journal(session: Session, start_us: int, end_us: int, feeder_id: int | None = None,
            rule: str | None = None, limit: int = 1000, cursor: str | None = None,
            priority: str | None = None, category: str | None = None,
            events: Sequence[str] | None = None) -> JournalPage:
    """The append-only journal in recording order (causal order: an entry never precedes its
    cause), a page of at most ``limit`` entries after ``cursor``."""
    rules = check_filters(session, feeder_id, rule, category)
    query = (select(JournalRow).where(JournalRow.event_us >= start_us,
                                      JournalRow.event_us <= end_us,
                                      JournalRow.id > _after_id(cursor))
             .order_by(JournalRow.id).limit(limit + 1))
    if feeder_id is not None:
        query = query.where(JournalRow.feeder_id == feeder_id)
    if rule is not None:
        query = query.where(JournalRow.rule == rule)
    if rules is not None:
        query = query.where(JournalRow.rule.in_(rules))
    if priority is not None:
        query = query.where(JournalRow.priority == priority)
    if events:
        query = query.where(JournalRow.event.in_(list(events)))
    rows = list(session.scalars(query))
    more = len(rows) > limit
    rows = rows[:limit]
    return JournalPage([journal_public(j) for j in rows],
                       f"{CURSOR_PREFIX}{rows[-1].id}" if more and rows else None)


def comments(session: Session, feeder_id: int, rule: str) -> list[JournalEntryPublic]:
    """The comments operators wrote on one alarm, oldest first."""
    check_filters(session, feeder_id, rule)
    rows = session.scalars(select(JournalRow).where(
        JournalRow.feeder_id == feeder_id, JournalRow.rule == rule,
        JournalRow.event == "comment").order_by(JournalRow.id))
    return [journal_public(j) for j in rows]


def kpis(session: Session, start_us: int, end_us: int) -> KpisPublic:
    """EEMUA 191 figures over the window: alarm rate, floods, chattering, standing alarms."""
    rows = session.execute(select(JournalRow.feeder_id, JournalRow.rule, JournalRow.event,
                                  JournalRow.event_us)
                           .where(JournalRow.event_us >= start_us,
                                  JournalRow.event_us <= end_us)).all()
    activations = [r for r in rows if r.event in ("activated", "re_alarm")]
    intervals = Counter((r.event_us - start_us) // TEN_MIN_US for r in activations)
    windows = max(1.0, (end_us - start_us) / TEN_MIN_US)
    per_alarm = Counter((r.feeder_id, r.rule) for r in activations)
    chattering = {(r.feeder_id, r.rule) for r in rows if r.event == "chattering"}
    standing = session.scalars(select(AlarmRow).where(
        AlarmRow.state.in_(lifecycle.ANNUNCIATED))).all()
    return KpisPublic(
        start=from_us(start_us), end=from_us(end_us), activations=len(activations),
        alarms_per_10_min=len(activations) / windows,
        peak_per_10_min=max(intervals.values(), default=0),
        flood_intervals=sum(1 for n in intervals.values() if n > FLOOD_PER_10_MIN),
        flood_threshold_per_10_min=FLOOD_PER_10_MIN, standing_alarms=len(standing),
        top=[TopAlarm(feeder_id=f, rule=r, activations=n, chattering=(f, r) in chattering)
             for (f, r), n in per_alarm.most_common(10)])


def calibration_public(row: CalibrationRow) -> CalibrationPublic:
    return CalibrationPublic(feeder_id=row.feeder_id, k=row.k, spread=row.spread,
                             samples=row.samples, start=from_us(row.start_us),
                             end=from_us(row.end_us), effective=from_us(row.effective_us),
                             accepted_by=row.accepted_by, created=from_us(row.created_us))


def current_calibration(session: Session, feeder_id: int) -> CalibrationPublic:
    get_feeder(session, feeder_id)
    row = latest_calibration(session, feeder_id)
    if row is None:
        raise NotFoundError("calibration for feeder", feeder_id)
    return calibration_public(row)

