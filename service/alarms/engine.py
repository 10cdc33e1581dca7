"""The alarm engine: the ingest pipeline's hook, and the only writer of alarm rows.

For each feeder in a stored batch it loads the feeder's rule state (row-locked on PostgreSQL, so
one process owns a feeder's alarms at a time), steps the rules through the readings in event
time, turns condition changes into ISA-18.2 transitions, and writes the alarm rows, the journal
and the webhook outbox in the batch's own transaction.
"""

from __future__ import annotations

import uuid
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, func, select, update
from sqlalchemy.orm import Session

from core.channels import BY_CODE, SCREW_TORQUE
from core.clock import iso_z, now_us
from service.alarms import lifecycle
from service.alarms.calibration import MIN_BUCKETS, calibrate
from service.alarms.rules import (
    DEFAULT_RULES,
    Evaluator,
    FeederContext,
    Outcome,
    RuleConfig,
    rule_configs,
)
from service.errors import InvalidInputError
from service.feeders import assignment_at, drive_of, model_feedstock, model_geometry
from service.ingest import Reading
from service.predictions import unit_result
from service.tables import (
    AlarmRow,
    CalibrationRow,
    FeederRow,
    FeedstockRow,
    JournalRow,
    ReadingRow,
    RuleStateRow,
)
from service.webhooks.outbox import enqueue

CHATTER_COUNT = 3
"""Activations within :data:`CHATTER_WINDOW_US` that make an alarm chattering"""
CHATTER_WINDOW_US = 60_000_000


def feeder_context(session: Session, feeder: FeederRow, at_us: int) -> FeederContext:
    """Drive rating, limits, model (per Pa, for the feedstock at ``at_us``) and calibration."""
    rated = drive_of(feeder).rated_screw_torque_nm
    torque_per_pa = peak_ratio = None
    assignment = assignment_at(session, feeder.id, at_us)
    if assignment is not None:
        feedstock = session.get(FeedstockRow, assignment.feedstock_id)
        if feedstock is not None:
            unit = unit_result(model_geometry(feeder), model_feedstock(feedstock),
                               feeder.trailing_flight)
            torque_per_pa, peak_ratio = unit.torque.total_nm, unit.peak_pressure_pa
    calibration = latest_calibration(session, feeder.id)
    return FeederContext(rated, feeder.rated_screw_speed_rad_s, feeder.max_plug_pressure_pa,
                         torque_per_pa, peak_ratio,
                         calibration.k if calibration else None,
                         calibration.spread if calibration else None,
                         rule_configs(feeder.bands))


def latest_calibration(session: Session, feeder_id: int) -> CalibrationRow | None:
    return session.scalars(select(CalibrationRow).where(CalibrationRow.feeder_id == feeder_id)
                           .order_by(CalibrationRow.created_us.desc(),
                                     CalibrationRow.id.desc()).limit(1)).first()


@dataclass
class FeederAlarms:
    """One feeder's alarms while a batch or an action is applied."""

    session: Session
    feeder: FeederRow
    rules: dict[str, RuleConfig]
    rows: dict[str, AlarmRow]

    @classmethod
    def load(cls, session: Session, feeder: FeederRow) -> FeederAlarms:
        rows = {r.rule: r for r in session.scalars(
            select(AlarmRow).where(AlarmRow.feeder_id == feeder.id))}
        return cls(session, feeder, rule_configs(feeder.bands), rows)

    def row(self, rule: str, at_us: int) -> AlarmRow:
        if rule not in self.rows:
            config = self.rules.get(rule, DEFAULT_RULES.get(rule))
            row = AlarmRow(feeder_id=self.feeder.id, rule=rule, state=lifecycle.NORMAL,
                           active=False, priority=config.priority if config else "low",
                           message="", changed_us=at_us, out_of_service=False, activations="")
            self.session.add(row)
            self.rows[rule] = row
        return self.rows[rule]

    def apply(self, rule: str, transition: lifecycle.Transition | None, at_us: int, actor: str,
              value: float | None = None, limit: float | None = None, message: str = "",
              notify: bool = True) -> None:
        """Write a transition to the alarm row, the journal and (if ``notify``) the outbox."""
        if transition is None:
            return
        row, a = self.row(rule, at_us), transition.alarm
        row.state, row.active = a.state, a.active
        row.activated_us, row.acked_us, row.changed_us = a.activated_us, a.acked_us, at_us
        if value is not None:
            row.value, row.limit_value = value, limit
        if message:
            row.message = message
        event = transition.event
        self.session.add(JournalRow(feeder_id=self.feeder.id, rule=rule, event=event,
                                    state=a.state, priority=row.priority, value=row.value,
                                    limit_value=row.limit_value, actor=actor,
                                    message=message or row.message, event_us=at_us,
                                    recorded_us=now_us()))
        if event == "activated":
            self._count_activation(row, rule, at_us)
        if notify and event != "condition_changed_hidden":
            self.session.flush()
            enqueue(self.session.connection(), alarm_event(self.feeder, row, event, actor,
                                                             at_us, self.rules))

    def _count_activation(self, row: AlarmRow, rule: str, at_us: int) -> None:
        recent = [int(t) for t in row.activations.split(",") if t]
        recent = [t for t in recent if at_us - t < CHATTER_WINDOW_US] + [at_us]
        row.activations = ",".join(str(t) for t in recent[-10:])
        if len(recent) == CHATTER_COUNT:
            self.session.add(JournalRow(
                feeder_id=self.feeder.id, rule=rule, event="chattering", state=row.state,
                priority=row.priority, value=row.value, limit_value=row.limit_value,
                actor="engine", message=f"{len(recent)} activations within 60 s",
                event_us=at_us, recorded_us=now_us()))

    def lifecycle_of(self, rule: str) -> lifecycle.Alarm:
        row = self.rows.get(rule)
        if row is None:
            return lifecycle.Alarm()
        return lifecycle.Alarm(row.state, row.active, row.activated_us, row.acked_us)


def alarm_event(feeder: FeederRow, row: AlarmRow, transition: str, actor: str, at_us: int,
                rules: dict[str, RuleConfig]) -> dict[str, Any]:
    """The webhook / journal event for one transition (see service/webhooks)."""
    config = rules.get(row.rule) or DEFAULT_RULES.get(row.rule)
    return {
        "type": "alarm.transition", "event_id": f"evt_{uuid.uuid4().hex}",
        "time": iso_z(at_us), "feeder": {"id": feeder.id, "name": feeder.name},
        "alarm": {"rule": row.rule, "title": config.title if config else row.rule,
                  "category": config.category if config else "data_quality",
                  "priority": row.priority},
        "transition": transition, "state": row.state, "active": row.active,
        "value": row.value, "limit": row.limit_value, "message": row.message,
        "active_since": iso_z(row.activated_us) if row.activated_us else None, "actor": actor,
    }


class AlarmEngine:
    """Evaluates the rules on every stored batch (an :class:`IngestPipeline` hook)."""

    def __call__(self, conn: Connection, readings: Sequence[Reading]) -> None:
        by_feeder: dict[int, list[Reading]] = defaultdict(list)
        for r in readings:
            by_feeder[r.feeder_id].append(r)
        session = Session(bind=conn)
        for feeder_id, batch in by_feeder.items():
            batch.sort(key=lambda r: r.ts_us)
            self._feeder_batch(session, feeder_id, batch)
        session.flush()

    def _feeder_batch(self, session: Session, feeder_id: int, batch: list[Reading]) -> None:
        feeder = session.get(FeederRow, feeder_id)
        if feeder is None:
            return
        state_row = _locked_state(session, feeder_id)
        evaluator = Evaluator.load(state_row.state)
        ctx = feeder_context(session, feeder, batch[-1].ts_us)
        alarms = FeederAlarms.load(session, feeder)
        wall = now_us()
        for reading in batch:
            channel = BY_CODE[reading.channel].name
            for outcome in evaluator.step(ctx, channel, reading.ts_us, reading.value, wall):
                apply_outcome(alarms, outcome)
        for rule, config in ctx.rules.items():
            alarms.apply(rule, lifecycle.re_alarm(alarms.lifecycle_of(rule), evaluator.clock_us,
                                                  int(config.re_alarm_s * 1e6)),
                         evaluator.clock_us, "engine")
        state_row.state, state_row.updated_us = evaluator.dump(), wall

    def tick(self, session: Session, wall_us: int) -> None:
        """Wall-clock work: stale channels and expired shelves, for every feeder."""
        for feeder_id in list(session.scalars(select(RuleStateRow.feeder_id))):
            self._tick_feeder(session, feeder_id, wall_us)
        session.flush()

    def _tick_feeder(self, session: Session, feeder_id: int, wall_us: int) -> None:
        # Take the feeder's state under its lock *before* reading it, as ingest does: a tick
        # working from a stale copy would overwrite a batch that committed in between. (On
        # SQLite the no-op UPDATE takes the write lock; on PostgreSQL FOR UPDATE the row's.)
        session.execute(update(RuleStateRow).where(RuleStateRow.feeder_id == feeder_id)
                        .values(updated_us=RuleStateRow.updated_us))
        state_row = _locked_state(session, feeder_id)
        feeder = session.get(FeederRow, feeder_id)
        if feeder is None:
            return
        auto_calibrate(session, feeder)
        evaluator = Evaluator.load(state_row.state)
        ctx = feeder_context(session, feeder, evaluator.clock_us or wall_us)
        alarms = FeederAlarms.load(session, feeder)
        outcomes = evaluator.check_stale(ctx, wall_us)
        for outcome in outcomes:
            apply_outcome(alarms, outcome)
        for rule, row in list(alarms.rows.items()):
            if row.state == lifecycle.SHELVED and row.shelved_until_us is not None \
                    and row.shelved_until_us <= wall_us:
                row.shelved_until_us = row.shelved_by = row.shelve_reason = None
                alarms.apply(rule, lifecycle.unhide(alarms.lifecycle_of(rule),
                                                    lifecycle.SHELVED, wall_us),
                             wall_us, "engine", message="shelve expired")
        if outcomes:
            state_row.state = evaluator.dump()


def auto_calibrate(session: Session, feeder: FeederRow) -> CalibrationRow | None:
    """Learn a calibration from the feeder's first ``bands["auto_calibrate_s"]`` seconds of
    torque, once, if it has none (the first minutes after commissioning are taken as healthy)."""
    window_s = (feeder.bands or {}).get("auto_calibrate_s")
    if not isinstance(window_s, int | float) or window_s <= 0:
        return None
    if latest_calibration(session, feeder.id) is not None:
        return None
    first, last = session.execute(
        select(func.min(ReadingRow.ts_us), func.max(ReadingRow.ts_us)).where(
            ReadingRow.feeder_id == feeder.id,
            ReadingRow.channel == SCREW_TORQUE.code)).one()
    if first is None or last - first < window_s * 1e6:
        return None
    bucket_us = max(1, int(window_s * 1e6 / (4 * MIN_BUCKETS)))
    try:
        return calibrate(session, feeder.id, first, first + int(window_s * 1e6), bucket_us,
                         "auto: first healthy minutes")
    except InvalidInputError:
        return None


def apply_outcome(alarms: FeederAlarms, outcome: Outcome) -> None:
    current = alarms.lifecycle_of(outcome.rule)
    if outcome.kind == "suppression":
        transition = (lifecycle.hide(current, lifecycle.SUPPRESSED) if outcome.active
                      else lifecycle.unhide(current, lifecycle.SUPPRESSED, outcome.at_us))
    else:
        transition = lifecycle.on_condition(current, outcome.active, outcome.at_us)
    alarms.apply(outcome.rule, transition, outcome.at_us, "engine", outcome.value,
                 outcome.limit, outcome.message)


def _locked_state(session: Session, feeder_id: int) -> RuleStateRow:
    """The feeder's rule-state row, created if missing, locked FOR UPDATE on PostgreSQL."""
    query = (select(RuleStateRow).where(RuleStateRow.feeder_id == feeder_id).with_for_update()
             .execution_options(populate_existing=True))
    row = session.scalars(query).first()
    if row is None:
        row = RuleStateRow(feeder_id=feeder_id, state={}, updated_us=now_us())
        session.add(row)
        session.flush()
    return row
