"""The alarm engine: the ingest pipeline's hook, and the only writer of alarm rows.

For each feeder in a stored batch it locks the feeder's rule state (creating it race-free:
insert-if-absent, then lock), steps the evaluator through the readings in event time with the
feedstock and the calibration holding at each reading's own time, turns condition changes into
ISA-18.2 transitions, and writes the alarm rows, the journal, the webhook outbox, and what was
learned (a calibration from the first healthy seconds, the band's history) in the batch's own
transaction. What it reads besides the rule state it keeps between batches (:class:`Known`),
good while the rule state's ``context_version`` has not moved.

No alarm failure costs a reading: a feeder's first alarm write of a batch opens a SAVEPOINT; if
the evaluation then raises, its alarm writes are rolled back, the readings stay stored and
acknowledged, the failure is logged with the feeder and the rule, and the feeder gets
``dq_alarms_not_evaluated`` until an evaluation succeeds again. A batch that writes no alarm
(the usual one) writes only its rule state, after everything that could fail; on PostgreSQL,
where any failed statement aborts the transaction, the savepoint opens before the rule-state
lock whatever the batch.
"""

from __future__ import annotations

import json
import logging
import secrets
import uuid
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, replace
from typing import Any
from weakref import WeakKeyDictionary

from sqlalchemy import Connection, Engine, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from core.clock import iso_z, now_us
from model import Feedstock
from service.alarms import lifecycle, vector
from service.alarms.band import Limits
from service.alarms.evaluator import Calibration, Evaluator, Learned, RuleError
from service.alarms.rules import (
    NOT_EVALUATED,
    RULESET,
    FeederContext,
    Outcome,
    RuleConfig,
    RuleSet,
)
from service.feeders import drive_of, model_feedstock, model_geometry
from service.ingest import Reading, batch_arrays, batch_session
from service.predictions import unit_result
from service.read_cache import LOCK_ONLY
from service.tables import (
    AlarmRow,
    CalibrationRow,
    FeederRow,
    FeedstockAssignmentRow,
    FeedstockRow,
    JournalRow,
    RuleStateRow,
)
from service.webhooks.outbox import enqueue

log = logging.getLogger("plugwatch.alarms")

CHATTER_COUNT = 3
"""Activations within :data:`CHATTER_WINDOW_US` that make an alarm chattering"""
CHATTER_WINDOW_US = 60_000_000
Clock = Callable[[], int]


# ------------------------------------------------------------------------- the context


def base_context(feeder: FeederRow, ruleset: RuleSet = RULESET) -> FeederContext:
    """The feeder's context without a feedstock (drive, limits, rule configuration)."""
    bands = feeder.bands or {}
    auto = bands.get("auto_calibrate_s")
    return FeederContext(drive_of(feeder).rated_screw_torque_nm, feeder.rated_screw_speed_rad_s,
                         feeder.max_plug_pressure_pa, None, None, ruleset.configs(bands),
                         auto_calibrate_s=float(auto) if isinstance(auto, int | float)
                         and auto > 0 else None, ruleset=ruleset)


def contexts(session: Session, feeder: FeederRow, start_us: int, end_us: int,
             ruleset: RuleSet = RULESET) -> list[tuple[int, FeederContext]]:
    """(from [µs], context) for every feedstock holding within [start, end], in time order:
    each reading is judged with the model of the feedstock loaded at its own time."""
    base = base_context(feeder, ruleset)
    return timeline(base, assignments(session, feeder.id, end_us), start_us, end_us,
                    lambda row, feedstock: feedstock_context(base, feeder, row.start_us,
                                                             model_feedstock(feedstock)))


@dataclass(frozen=True, slots=True)
class AssignmentSeen:
    """A feedstock assignment as the engine keeps it between batches."""

    start_us: int
    """When it took effect [µs since the epoch]"""


Assignment = tuple[FeedstockAssignmentRow | AssignmentSeen, FeedstockRow | FeederContext | None]
"""A feedstock assignment (anything with its ``start_us``) and what it loads, or the context it
makes (None: nothing)"""


def assignments(session: Session, feeder_id: int, until_us: int | None = None
                ) -> list[tuple[FeedstockAssignmentRow, FeedstockRow | None]]:
    """The feeder's feedstock assignments starting at or before ``until_us`` [µs] (all when
    None), each with its feedstock (one query), in (start, id) order."""
    query = (select(FeedstockAssignmentRow, FeedstockRow)
             .outerjoin(FeedstockRow, FeedstockRow.id == FeedstockAssignmentRow.feedstock_id)
             .where(FeedstockAssignmentRow.feeder_id == feeder_id)
             .order_by(FeedstockAssignmentRow.start_us, FeedstockAssignmentRow.id))
    if until_us is not None:
        query = query.where(FeedstockAssignmentRow.start_us <= until_us)
    return [(row, feedstock) for row, feedstock in session.execute(query)]


def timeline(base: FeederContext, rows: Sequence[Assignment], start_us: int, end_us: int,
             context_of: Callable[[Any, Any], FeederContext]) -> list[tuple[int, FeederContext]]:
    """:func:`contexts` from the feeder's assignments in (start, id) order: the one holding at
    ``start_us`` and those starting up to ``end_us``, each made by ``context_of(row,
    feedstock)``; ``base`` where none holds."""
    holding = [r for r in rows if r[0].start_us <= start_us][-1:]
    later = [r for r in rows if start_us < r[0].start_us <= end_us]
    out: list[tuple[int, FeederContext]] = [] if holding else [(start_us, base)]
    for row, feedstock in holding + later:
        if feedstock is None:
            continue
        out.append((row.start_us, context_of(row, feedstock)))
    return out or [(start_us, base)]


def feedstock_context(base: FeederContext, feeder: FeederRow, since_us: int,
                      feedstock: Feedstock) -> FeederContext:
    """The feeder's context while ``feedstock`` is loaded (since ``since_us`` [µs]): the model
    per Pa."""
    unit = unit_result(model_geometry(feeder), feedstock, feeder.trailing_flight)
    return replace(base, torque_per_pa=unit.torque.total_nm, peak_ratio=unit.peak_pressure_pa,
                   feedstock_since_us=since_us)


def latest_calibration(session: Session, feeder_id: int) -> CalibrationRow | None:
    """The calibration holding last in event time (the latest posted among equals)."""
    return session.scalars(select(CalibrationRow).where(
        CalibrationRow.feeder_id == feeder_id, CalibrationRow.kind == "calibration")
        .order_by(CalibrationRow.effective_us.desc(), CalibrationRow.id.desc()).limit(1)).first()


def calibration_of(row: CalibrationRow) -> Calibration:
    return Calibration(row.k, row.spread, row.samples, row.effective_us, row.id)


def new_calibrations(session: Session, feeder_id: int,
                     current: Calibration | None) -> list[CalibrationRow]:
    """Calibrations stored since the one the evaluator holds, in event-time order."""
    query = select(CalibrationRow).where(CalibrationRow.feeder_id == feeder_id,
                                         CalibrationRow.kind == "calibration")
    if current is not None and current.source_id is not None:
        query = query.where(CalibrationRow.id > current.source_id)
    return list(session.scalars(query.order_by(CalibrationRow.effective_us, CalibrationRow.id)))


# --------------------------------------------------------------------------- the alarms


@dataclass
class FeederAlarms:
    """One feeder's alarms while a batch or an action is applied."""

    session: Session
    feeder: FeederRow
    rules: dict[str, RuleConfig]
    rows: dict[str, AlarmRow]
    clock: Clock = now_us

    @classmethod
    def load(cls, session: Session, feeder: FeederRow, clock: Clock = now_us,
             ruleset: RuleSet = RULESET) -> FeederAlarms:
        rows = {r.rule: r for r in session.scalars(
            select(AlarmRow).where(AlarmRow.feeder_id == feeder.id))}
        return cls(session, feeder, ruleset.configs(feeder.bands), rows, clock)

    def row(self, rule: str, at_us: int) -> AlarmRow:
        if rule not in self.rows:
            config = self.rules.get(rule)
            row = AlarmRow(feeder_id=self.feeder.id, rule=rule, state=lifecycle.NORMAL,
                           active=False, priority=config.priority if config else "low",
                           message="", changed_us=at_us, out_of_service=False,
                           shelve_one_shot=False, activations="")
            self.session.add(row)
            self.rows[rule] = row
        return self.rows[rule]

    def apply(self, rule: str, transition: lifecycle.Transition | None, at_us: int, actor: str,
              value: float | None = None, limit: float | None = None, message: str = "",
              notify: bool = True, of_condition: bool = True) -> None:
        """Write a transition to the alarm row, the journal and (if ``notify``) the outbox;
        ``of_condition``: the message describes the condition (an operator's words do not
        replace it on the alarm, only in the journal)."""
        if transition is None:
            return
        row, a = self.row(rule, at_us), transition.alarm
        row.state, row.active = a.state, a.active
        row.activated_us, row.acked_us, row.changed_us = a.activated_us, a.acked_us, at_us
        if value is not None:
            row.value, row.limit_value = value, limit
        if message and of_condition:
            row.message = message
        event = transition.event
        self.journal(row, event, actor, message or row.message, at_us)
        if event == "activated":
            self._count_activation(row, rule, at_us)
        if notify and event != "condition_changed_hidden":
            self.session.flush()
            enqueue(self.session.connection(), alarm_event(self.feeder, row, event, actor,
                                                             at_us))

    def journal(self, row: AlarmRow, event: str, actor: str, message: str,
                at_us: int) -> JournalRow:
        entry = JournalRow(feeder_id=self.feeder.id, rule=row.rule, event=event,
                           state=row.state, priority=row.priority, value=row.value,
                           limit_value=row.limit_value, actor=actor, message=message,
                           event_us=at_us, recorded_us=self.clock())
        self.session.add(entry)
        return entry

    def _count_activation(self, row: AlarmRow, rule: str, at_us: int) -> None:
        recent = [int(t) for t in row.activations.split(",") if t]
        recent = [t for t in recent if at_us - t < CHATTER_WINDOW_US] + [at_us]
        row.activations = ",".join(str(t) for t in recent[-10:])
        if len(recent) == CHATTER_COUNT:
            self.journal(row, "chattering", "engine", f"{len(recent)} activations within 60 s",
                         at_us)

    def lifecycle_of(self, rule: str) -> lifecycle.Alarm:
        row = self.rows.get(rule)
        if row is None:
            return lifecycle.Alarm()
        return lifecycle.Alarm(row.state, row.active, row.activated_us, row.acked_us)

    def unshelve(self, rule: str, at_us: int, actor: str, message: str) -> bool:
        """Take the alarm off the shelf (manual, expired, or one-shot cleared)."""
        transition = lifecycle.unhide(self.lifecycle_of(rule), lifecycle.SHELVED, at_us)
        if transition is None:
            return False
        row = self.row(rule, at_us)
        row.shelved_until_us = row.shelved_by = row.shelve_reason = None
        row.shelve_one_shot = False
        self.apply(rule, transition, at_us, actor, message=message, of_condition=False)
        return True


def alarm_event(feeder: FeederRow, row: AlarmRow, transition: str, actor: str,
                at_us: int) -> dict[str, Any]:
    """The webhook / journal event for one transition (see service/webhooks)."""
    rule = RULESET.rules.get(row.rule)
    return {
        "type": "alarm.transition", "event_id": f"evt_{uuid.uuid4().hex}",
        "time": iso_z(at_us), "feeder": {"id": feeder.id, "name": feeder.name},
        "alarm": {"rule": row.rule, "title": rule.title if rule else row.rule,
                  "category": rule.category if rule else "system",
                  "hazard": rule.hazard if rule else None, "priority": row.priority},
        "transition": transition, "state": row.state, "active": row.active,
        "value": row.value, "limit": row.limit_value, "message": row.message,
        "active_since": iso_z(row.activated_us) if row.activated_us else None, "actor": actor,
    }


def apply_outcome(alarms: FeederAlarms, outcome: Outcome) -> None:
    current = alarms.lifecycle_of(outcome.rule)
    if outcome.kind == "suppression":
        transition = (lifecycle.hide(current, lifecycle.SUPPRESSED) if outcome.active
                      else lifecycle.unhide(current, lifecycle.SUPPRESSED, outcome.at_us))
    else:
        transition = lifecycle.on_condition(current, outcome.active, outcome.at_us)
    alarms.apply(outcome.rule, transition, outcome.at_us, "engine", outcome.value,
                 outcome.limit, outcome.message)
    row = alarms.rows.get(outcome.rule)
    if (outcome.kind == "condition" and not outcome.active and row is not None
            and row.state == lifecycle.SHELVED and row.shelve_one_shot):
        alarms.unshelve(outcome.rule, outcome.at_us, "engine",
                        "one-shot shelve cleared: returned to normal")


# ------------------------------------------------------------------------- the rule state


def locked_state(session: Session, feeder_id: int, wall_us: int) -> RuleStateRow:
    """The feeder's rule-state row, locked (FOR UPDATE on PostgreSQL; SQLite serialises
    writers), created race-free: insert-if-absent, then lock. A new row's ``context_version``
    is random, as the triggers' stamps are (migration 0010)."""
    query = (select(RuleStateRow).where(RuleStateRow.feeder_id == feeder_id).with_for_update()
             .execution_options(populate_existing=True))
    row = session.scalars(query).first()
    if row is not None:
        return row
    dialect = postgresql if session.get_bind().dialect.name == "postgresql" else sqlite
    session.execute(dialect.insert(RuleStateRow).values(
        feeder_id=feeder_id, state={}, updated_us=wall_us,
        context_version=secrets.randbits(62)).on_conflict_do_nothing(
        index_elements=["feeder_id"]))
    return session.scalars(query).one()


def locked_state_values(session: Session, feeder_id: int, wall_us: int
                        ) -> tuple[dict[str, Any], dict[str, Any] | None, int]:
    """:func:`locked_state` as plain values, (state, band learner, ``context_version``): one
    statement in the driver's own SQL (every batch runs it for each of its feeders; no ORM
    row to load and flush, nothing to compile)."""
    conn = session.connection()
    postgres = conn.dialect.name == "postgresql"
    query = ("SELECT state, learner, context_version FROM rule_state WHERE feeder_id = %s FOR "
             "UPDATE" if postgres else  # SQLite: the batch already holds the write lock
             "SELECT state, learner, context_version FROM rule_state WHERE feeder_id = ?")
    row = conn.exec_driver_sql(query, (feeder_id,)).first()
    if row is None:
        locked_state(session, feeder_id, wall_us)
        row = conn.exec_driver_sql(query, (feeder_id,)).one()
    state, learner, version = row
    if not postgres:  # SQLite hands the JSON back as text (psycopg decodes it)
        state, learner = json.loads(state), json.loads(learner) if learner else None
    return state, learner, int(version)


def save_state(session: Session, feeder_id: int, evaluator: Evaluator, wall_us: int) -> None:
    """Write the evaluator's state (and its band learner when it changed): one UPDATE, in the
    driver's own SQL as :func:`locked_state_values`. Its JSON is made here, where a value JSON
    cannot hold (NaN, infinity) raises before anything is sent: PostgreSQL would refuse it and
    abort the batch's transaction."""
    conn = session.connection()
    mark = "%s::json" if conn.dialect.name == "postgresql" else "?"
    columns = {"state": json.dumps(evaluator.dump(), allow_nan=False)}
    if evaluator.learner_changed:
        columns["learner"] = json.dumps(evaluator.dump_learner(), allow_nan=False)
    assignments = ", ".join(f"{name} = {mark}" for name in columns)
    plain = mark.removesuffix("::json")
    conn.exec_driver_sql(f"UPDATE rule_state SET {assignments}, updated_us = {plain} WHERE "
                         f"feeder_id = {plain}", (*columns.values(), wall_us, feeder_id))
    evaluator.learner_changed = False


def load_evaluator(row: RuleStateRow) -> Evaluator:
    return Evaluator.load(row.state, row.learner)


def save_evaluator(row: RuleStateRow, evaluator: Evaluator, wall_us: int) -> None:
    row.state, row.updated_us = evaluator.dump(), wall_us
    if evaluator.learner_changed:
        row.learner = evaluator.dump_learner()
        evaluator.learner_changed = False


def store_learned(session: Session, feeder: FeederRow, evaluator: Evaluator, item: Learned,
                  wall_us: int, actor: str = "engine", note: str = "") -> None:
    """Store a calibration learned in event time, or a line of the band's history."""
    calibration = evaluator.calibration
    if item.kind == "calibration" and item.fit is not None:
        row = CalibrationRow(feeder_id=feeder.id, k=item.fit.k, spread=item.fit.spread,
                             samples=item.fit.samples, start_us=item.start_us or item.at_us,
                             end_us=item.end_us or item.at_us,
                             accepted_by="auto: first healthy minutes", created_us=wall_us,
                             kind="calibration", effective_us=item.at_us, note=note)
        session.add(row)
        session.flush()
        if calibration is not None and calibration.source_id is None:
            evaluator.calibration = replace(calibration, source_id=row.id)
        return
    if item.band is None or calibration is None:
        return
    session.add(band_row(feeder.id, evaluator, item.band, item.at_us, wall_us, actor, note))


def band_row(feeder_id: int, evaluator: Evaluator, band: Limits, at_us: int, wall_us: int,
             actor: str, note: str) -> CalibrationRow:
    """One line of the band's history: the band, and how it was learned."""
    calibration = evaluator.calibration
    assert calibration is not None
    stats, k = evaluator.learner.stats, calibration.k
    return CalibrationRow(
        feeder_id=feeder_id, kind="band", k=k, spread=calibration.spread,
        samples=stats.samples if stats else 0,
        start_us=stats.window_start_us if stats else at_us,
        end_us=stats.window_end_us if stats else at_us, accepted_by=actor, created_us=wall_us,
        effective_us=at_us, mode=band.mode, lower_ratio=band.lower, upper_ratio=band.upper,
        q_low_ratio=stats.q_low / k if stats else None,
        median_ratio=stats.median / k if stats else None,
        q_high_ratio=stats.q_high / k if stats else None, note=note)


# ------------------------------------------------------------- what is kept between batches


@dataclass(frozen=True, slots=True)
class Known:
    """What a feeder's evaluation reads besides its rule state, as the database held it at one
    ``rule_state.context_version`` (which every write of any of it changes: migration 0010),
    with the feeder's contexts made from the feeder as it was then."""

    version: int
    """The stamp it was read at"""
    base: FeederContext
    """The feeder's context without a feedstock"""
    assignments: list[tuple[AssignmentSeen, FeederContext | None]]
    """Every feedstock assignment of the feeder in (start, id) order, with the feeder's context
    while it holds (None: it loads nothing)"""
    calibrations: list[Calibration]
    """Every calibration of the feeder, in (effective time, id) order"""
    not_evaluated: bool
    """Whether ``dq_alarms_not_evaluated`` stands active"""

    def timeline(self, start_us: int, end_us: int) -> list[tuple[int, FeederContext]]:
        """:func:`contexts` from what is kept (the same list)."""
        return timeline(self.base, self.assignments, start_us, end_us,
                        lambda _row, context: context)

    def calibrations_after(self, current: Calibration | None) -> list[Calibration]:
        """:func:`new_calibrations` from what is kept (the same list)."""
        if current is None or current.source_id is None:
            return list(self.calibrations)
        return [c for c in self.calibrations if c.source_id is not None
                and c.source_id > current.source_id]


def read_known(session: Session, feeder: FeederRow, version: int, alarms: FeederAlarms,
               ruleset: RuleSet = RULESET) -> Known:
    """What :class:`Known` keeps, read from the database (``feeder`` as of ``version``)."""
    base = base_context(feeder, ruleset)
    rows = [(AssignmentSeen(row.start_us), None if stock is None else feedstock_context(
        base, feeder, row.start_us, model_feedstock(stock)))
        for row, stock in assignments(session, feeder.id)]
    calibrations = [calibration_of(row) for row in new_calibrations(session, feeder.id, None)]
    standing = alarms.rows.get(NOT_EVALUATED)
    return Known(version, base, rows, calibrations,
                 standing is not None and standing.active)


# ---------------------------------------------------------------------------- the engine


class AlarmEngine:
    """Evaluates the rules on every stored batch (an :class:`IngestPipeline` hook).

    ``clock`` is the wall clock (µs), ``ruleset`` the rules (default :data:`RULESET`); a test
    or a replay harness may pass its own."""

    def __init__(self, clock: Clock = now_us, ruleset: RuleSet = RULESET, *,
                 vectorised: bool = True) -> None:
        self.clock = clock
        self.ruleset = ruleset
        self.vectorised = vectorised and vector.supported(ruleset)
        """Take a batch's quiet stretches over arrays (:mod:`service.alarms.vector`); False:
        every reading through :meth:`Evaluator.step` (the reference)"""
        self._kept: WeakKeyDictionary[Engine, dict[int, Known]] = WeakKeyDictionary()
        """What is kept of each feeder between batches, by database and feeder id"""

    def __call__(self, conn: Connection, readings: Sequence[Reading]) -> None:
        with batch_session(conn) as session:
            # feeders in id order, as the tick and the rollup hook take them: two batches naming
            # the same feeders in other orders must not deadlock on their rule-state locks
            batches = vector.by_feeder(readings, batch_arrays(conn, readings))
            for feeder_id, batch in sorted(batches.items(), key=lambda fb: fb[0]):
                self._guarded(session, feeder_id, batch)

    def _guarded(self, session: Session, feeder_id: int, batch: vector.FeederBatch) -> None:
        try:
            with ExitStack() as savepoint:
                opened: list[bool] = []

                def writing() -> None:
                    """Open the savepoint before the batch's first alarm write."""
                    if not opened:
                        savepoint.enter_context(session.begin_nested())
                        opened.append(True)

                if session.get_bind().dialect.name == "postgresql":
                    writing()  # a failed statement there aborts the transaction, readings too
                self._feeder_batch(session, feeder_id, batch, writing)
                session.flush()
        except Exception as error:
            rule = error.rule if isinstance(error, RuleError) else None
            log.exception("feeder %s: alarm rules not evaluated (rule %s); its %d readings are "
                          "stored", feeder_id, rule or "-", len(batch))
            self._not_evaluated(session, feeder_id, rule, error)

    def _not_evaluated(self, session: Session, feeder_id: int, rule: str | None,
                       error: Exception) -> None:
        wall = self.clock()
        message = (f"alarms of this feeder are not being evaluated: "
                   f"{'rule ' + rule if rule else 'the engine'} failed "
                   f"({type(error).__name__}: {error}); readings are stored")
        try:
            with session.begin_nested():
                feeder = session.get(FeederRow, feeder_id)
                if feeder is None:
                    return
                locked_state(session, feeder_id, wall)
                alarms = FeederAlarms.load(session, feeder, self.clock, self.ruleset)
                transition = lifecycle.on_condition(alarms.lifecycle_of(NOT_EVALUATED), True,
                                                    wall)
                alarms.apply(NOT_EVALUATED, transition, wall, "engine", message=message)
                session.flush()
        except Exception:
            log.exception("feeder %s: could not raise %s either", feeder_id, NOT_EVALUATED)

    def _feeder_batch(self, session: Session, feeder_id: int, batch: vector.FeederBatch,
                      writing: Callable[[], None]) -> None:
        """Evaluate one feeder's readings. ``writing`` is called before any alarm row, journal
        entry, message or calibration is written (it opens the savepoint that undoes them if
        the evaluation then fails); a batch that changes none of them writes only the rule
        state, in one statement whose JSON is checked first, so nothing can fail after a write
        and SQLite needs no savepoint."""
        feeder = session.get(FeederRow, feeder_id)
        if feeder is None:
            return
        wall = self.clock()
        state, learner, version = locked_state_values(session, feeder_id, wall)
        evaluator = Evaluator.load(state, learner)
        loaded: list[FeederAlarms] = []

        def feeder_alarms() -> FeederAlarms:  # read only when a batch changes an alarm
            if not loaded:
                loaded.append(FeederAlarms.load(session, feeder, self.clock, self.ruleset))
            return loaded[0]

        def on_outcome(outcome: Outcome) -> None:
            writing()
            apply_outcome(feeder_alarms(), outcome)

        def on_learned(item: Learned) -> None:
            writing()
            store_learned(session, feeder, evaluator, item, wall)

        known = self._known(session, feeder, version, feeder_alarms)
        vector.evaluate_batch(
            evaluator, known.timeline(batch.ts[0], batch.ts[-1]),
            known.calibrations_after(evaluator.calibration), batch, wall, on_outcome,
            on_learned, vectorised=self.vectorised)
        if loaded or known.not_evaluated:
            writing()
            self._evaluated(feeder_alarms(), wall)
        save_state(session, feeder_id, evaluator, wall)

    def _known(self, session: Session, feeder: FeederRow, version: int,
               feeder_alarms: Callable[[], FeederAlarms]) -> Known:
        """What is kept of the feeder, read again when its stamp has moved (read under the
        rule-state lock: no writer of any of it can commit before this batch does)."""
        kept = self._kept.setdefault(session.get_bind().engine, {})
        known = kept.get(feeder.id)
        if known is None or known.version != version:
            session.refresh(feeder)  # the feeder as of the stamp, not as the batch began
            known = kept[feeder.id] = read_known(session, feeder, version, feeder_alarms(),
                                                 self.ruleset)
        return known

    def _evaluated(self, alarms: FeederAlarms, wall_us: int) -> None:
        """An evaluation succeeded: a standing ``dq_alarms_not_evaluated`` returns to normal."""
        row = alarms.rows.get(NOT_EVALUATED)
        if row is not None and row.active:
            alarms.apply(NOT_EVALUATED, lifecycle.on_condition(alarms.lifecycle_of(
                NOT_EVALUATED), False, wall_us), wall_us, "engine",
                message="alarms are evaluated again")

    # ------------------------------------------------------------------- the wall clock

    def tick(self, session: Session, wall_us: int,
             feeder_ids: Sequence[int] | None = None) -> None:
        """Wall-clock work, for every feeder (or those of ``feeder_ids``): stale channels,
        expired shelves, re-alarms (one feeder failing is logged and leaves the others
        ticking)."""
        if feeder_ids is None:
            feeder_ids = self.ticked(session)
        for feeder_id in feeder_ids:
            try:
                with session.begin_nested():
                    self._tick_feeder(session, feeder_id, wall_us)
            except Exception:
                log.exception("feeder %s: wall-clock alarm work failed", feeder_id)
        session.flush()

    @staticmethod
    def ticked(session: Session) -> list[int]:
        """The feeders the tick judges (those with rule state), in id order."""
        return list(session.scalars(select(RuleStateRow.feeder_id)
                                    .order_by(RuleStateRow.feeder_id)))

    def _tick_feeder(self, session: Session, feeder_id: int, wall_us: int) -> None:
        # Take the feeder's state under its lock *before* reading it, as ingest does: a tick
        # working from a stale copy would overwrite a batch that committed in between. (On
        # SQLite the no-op UPDATE takes the write lock; on PostgreSQL FOR UPDATE the row's.)
        session.execute(update(RuleStateRow).where(RuleStateRow.feeder_id == feeder_id)
                        .values(updated_us=RuleStateRow.updated_us)
                        .execution_options(**{LOCK_ONLY: True}))  # cached reads stay good
        state_row = locked_state(session, feeder_id, wall_us)
        feeder = session.get(FeederRow, feeder_id)
        if feeder is None:
            return
        evaluator = Evaluator.load(state_row.state)
        ctx = base_context(feeder, self.ruleset)
        alarms = FeederAlarms.load(session, feeder, self.clock, self.ruleset)
        outcomes = evaluator.check_stale(ctx, wall_us)
        for outcome in outcomes:
            apply_outcome(alarms, outcome)
        for rule, row in list(alarms.rows.items()):
            if row.state == lifecycle.SHELVED and row.shelved_until_us is not None \
                    and row.shelved_until_us <= wall_us:
                alarms.unshelve(rule, row.shelved_until_us, "engine", "shelve expired")
            config = ctx.rules.get(rule)
            if config is not None and config.re_alarm_s > 0 and row.acked_us is not None:
                due_us = row.acked_us + int(config.re_alarm_s * 1e6)
                alarms.apply(rule, lifecycle.re_alarm(alarms.lifecycle_of(rule), wall_us,
                                                      int(config.re_alarm_s * 1e6)),
                             due_us, "engine", message="still active: annunciated again",
                             of_condition=False)
        if outcomes:
            state_row.state = evaluator.dump()
