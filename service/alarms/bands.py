"""A feeder's learned band as the API shows it and an admin steers it: the band in force and
how it was learned, its history, freeze / unfreeze, reset, override / clear.

The band lives in the feeder's rule state (the engine learns it in event time); an admin action
takes the same row lock as ingest, changes the learner, and records a line of the history with
the actor and the reason, holding from the feeder's event clock.
"""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy import select
from sqlalchemy.orm import Session

from core.clock import from_us, now_us
from service.alarms.band import (
    CEILING_ABOVE,
    CEILING_BELOW,
    HOLD_S,
    LEARN_TIME_S,
    LEARN_WINDOW_S,
    Q_HIGH,
    Q_LOW,
    SMOOTH_S,
    BandLearner,
)
from service.alarms.engine import (
    band_row,
    base_context,
    contexts,
    load_evaluator,
    locked_state,
    save_evaluator,
)
from service.alarms.evaluator import ABOVE, BELOW, Evaluator
from service.alarms.rules import LOOSE_BELOW_BAND, PRESSURE
from service.errors import MissingInputError
from service.feeders import get_feeder
from service.schemas import BandHistoryEntryPublic, BandPublic
from service.tables import CalibrationRow, FeederRow, RuleStateRow

PLUG_LOOSE = "blowback_plug_loose"


def _calibrated(feeder_id: int, evaluator: Evaluator) -> None:
    if evaluator.calibration is None:
        raise MissingInputError(f"feeder {feeder_id} has no calibration yet, so no band: post "
                                f"one to /v1/feeders/{feeder_id}/calibration or set "
                                "bands.auto_calibrate_s")


def band_of(session: Session, feeder: FeederRow, evaluator: Evaluator) -> BandPublic:
    """The band in force for the evaluator's state, with how it was learned."""
    _calibrated(feeder.id, evaluator)
    calibration = evaluator.calibration
    assert calibration is not None
    ctx = base_context(feeder)
    limits = evaluator.limits(ctx)
    learner, k = evaluator.learner, calibration.k
    stats = learner.stats
    pressure = evaluator.value(PRESSURE)
    expected = None
    if pressure is not None and evaluator.clock_us:
        unit = contexts(session, feeder, evaluator.clock_us, evaluator.clock_us)[-1][1]
        if unit.torque_per_pa is not None:
            expected = k * unit.torque_per_pa * max(pressure, 0.0)
    loose = ctx.rules[PLUG_LOOSE].limit
    return BandPublic(
        feeder_id=feeder.id, mode=limits.mode, lower_ratio=limits.lower,
        upper_ratio=limits.upper, k=k, spread=calibration.spread,
        reactor_pressure_pa=pressure, expected_torque_nm=expected,
        lower_torque_nm=expected * limits.lower if expected is not None else None,
        upper_torque_nm=expected * limits.upper if expected is not None else None,
        plug_loose_fraction=min(loose, LOOSE_BELOW_BAND * limits.lower),
        samples=len(learner.history), held=len(learner.held),
        window_start=from_us(stats.window_start_us) if stats else None,
        window_end=from_us(stats.window_end_us) if stats else None,
        q_low_level=Q_LOW, q_low_ratio=stats.q_low / k if stats else None,
        median_ratio=stats.median / k if stats else None, q_high_level=Q_HIGH,
        q_high_ratio=stats.q_high / k if stats else None, frozen=learner.frozen,
        override=learner.override,
        clock=from_us(evaluator.clock_us) if evaluator.clock_us else None, bucket_s=SMOOTH_S,
        window_s=LEARN_WINDOW_S, learn_time_s=LEARN_TIME_S, hold_s=HOLD_S,
        floor_above=ctx.rules[ABOVE].limit, floor_below=ctx.rules[BELOW].limit,
        ceiling_above=CEILING_ABOVE, ceiling_below=CEILING_BELOW)


def current_band(session: Session, feeder_id: int) -> BandPublic:
    feeder = get_feeder(session, feeder_id)
    row = session.get(RuleStateRow, feeder_id)
    return band_of(session, feeder, load_evaluator(row) if row else Evaluator())


def band_history(session: Session, feeder_id: int, start_us: int,
                 end_us: int) -> list[BandHistoryEntryPublic]:
    """The bands that held within [start, end] of event time, oldest first."""
    get_feeder(session, feeder_id)
    rows = session.scalars(select(CalibrationRow).where(
        CalibrationRow.feeder_id == feeder_id, CalibrationRow.kind == "band",
        CalibrationRow.effective_us >= start_us, CalibrationRow.effective_us <= end_us)
        .order_by(CalibrationRow.effective_us, CalibrationRow.id))
    return [BandHistoryEntryPublic(
        feeder_id=r.feeder_id, time=from_us(r.effective_us), recorded=from_us(r.created_us),
        mode=r.mode or "", lower_ratio=r.lower_ratio, upper_ratio=r.upper_ratio, k=r.k,
        samples=r.samples, window_start=from_us(r.start_us), window_end=from_us(r.end_us),
        q_low_ratio=r.q_low_ratio, median_ratio=r.median_ratio, q_high_ratio=r.q_high_ratio,
        actor=r.accepted_by, note=r.note) for r in rows]


def _act(session: Session, feeder_id: int, actor: str, note: str,
         change: Callable[[BandLearner], None]) -> BandPublic:
    feeder = get_feeder(session, feeder_id)
    wall = now_us()
    state_row = locked_state(session, feeder_id, wall)
    evaluator = load_evaluator(state_row)
    _calibrated(feeder_id, evaluator)
    change(evaluator.learner)
    evaluator.learner_changed = True
    band = evaluator.limits(base_context(feeder))
    evaluator.recorded = band
    session.add(band_row(feeder_id, evaluator, band, evaluator.clock_us or wall, wall, actor,
                         note))
    save_evaluator(state_row, evaluator, state_row.updated_us)
    session.flush()
    return band_of(session, feeder, evaluator)


def act(session: Session, feeder_id: int, actor: str, action: str,
        reason: str) -> BandPublic:
    """``freeze`` (learning stops, the band stays), ``unfreeze``, or ``reset`` (history, held
    buckets, freeze and override forgotten: provisional again)."""
    def change(learner: BandLearner) -> None:
        if action == "reset":
            learner.reset()
            learner.set_override(None)
        learner.set_frozen(action == "freeze")

    return _act(session, feeder_id, actor, f"{action}: {reason}" if reason else action, change)


def override(session: Session, feeder_id: int, actor: str,
             bounds: tuple[float, float] | None, reason: str) -> BandPublic:
    """Set the band by hand, relative to the expected torque (None: back to the learned one)."""
    note = (f"override {bounds[0]:g} … {bounds[1]:g}: {reason}" if bounds
            else f"override cleared: {reason}")
    return _act(session, feeder_id, actor, note, lambda learner: learner.set_override(bounds))
