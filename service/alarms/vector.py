"""A batch's quiet stretches, evaluated over arrays (numpy) instead of reading by reading.

Most readings change nothing: no rule trips, nothing is pending, active or suppressed. For such
a stretch :func:`fast_forward` judges every rule of :data:`RULESET` at every reading at once
(each rule's verdict over arrays of the channels' latest values, the event clock, the flat-line
ages and the blown-plug window peaks as they stand after each reading), finds the first reading
at which a rule trips (or the band's bucket closes, which learns), and takes every reading
before it in one go, leaving the :class:`~service.alarms.evaluator.Evaluator` exactly as
stepping them one by one would have (:meth:`Evaluator.step` stays the reference, and
tests/test_alarm_vector.py checks the two against each other). The engine steps the reading
that trips (and whatever follows while anything is pending or active) through the reference.

What is reproduced, operation for operation, so the verdicts are bit-identical: the rules'
arithmetic in the same order on float64 (numpy's element-wise operations round as Python's
float operations do), event-time arithmetic on int64 (times below 2**53 µs, converted to float
exactly as Python converts them), the bucket's running sums by sequential accumulation
(``np.add.accumulate``: left to right, unlike ``np.sum``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import numpy.typing as npt

from core.channels import BY_CODE
from service.alarms.band import SMOOTH_US, STARTUP_S, Bucket
from service.alarms.evaluator import CALIBRATION_BUCKET_US, Calibration, Evaluator, Learned
from service.alarms.rules import (
    DIVE_WINDOW_S,
    LOOSE_BELOW_BAND,
    PLUG_MIN_RATIO,
    PRESSURE,
    PRESSURE_FALL,
    RULESET,
    RUNNING_FRACTION,
    SPEED,
    TORQUE,
    FeederContext,
    Outcome,
    RuleSet,
    blown_plug,
    plug_loose,
    plug_pressure,
    torque_above_model,
    torque_below_model,
    torque_high,
)
from service.ingest import BatchArrays, Reading

Floats = npt.NDArray[np.float64]
Ints = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]

DIVE_WINDOW_US = int(DIVE_WINDOW_S * 1e6)
STARTUP_US = int(STARTUP_S * 1e6)


@dataclass(frozen=True)
class Columns:
    """One feeder's batch as arrays, in the order it is evaluated (by time, stable)."""

    ts: Ints
    value: Floats
    code: npt.NDArray[np.int16]

    @classmethod
    def of(cls, ts: Any, value: Any, code: Any) -> Columns:
        return cls(np.asarray(ts, dtype=np.int64), np.asarray(value, dtype=np.float64),
                   np.asarray(code, dtype=np.int16))


def supported(ruleset: RuleSet) -> bool:
    """The fast path knows the judges of :data:`RULESET` only (a test's own rules are stepped
    one by one)."""
    return ruleset is RULESET


def quiet(ev: Evaluator, ctx: FeederContext) -> bool:
    """Nothing pending, active or suppressed: what a stretch needs to be taken at once."""
    return (not ev.pending_us and not any(ev.active.values())
            and not any(ev.suppressed.values()))


def fast_forward(ev: Evaluator, ctx: FeederContext, cols: Columns, start: int, end: int,
                 wall_us: int) -> int:
    """Take readings ``start`` .. ``end - 1`` of ``cols`` while no rule trips and no bucket
    closes (the evaluator must be :func:`quiet`); the index of the first reading not taken."""
    if end <= start:
        return start
    ts, value, code = cols.ts[start:end], cols.value[start:end], cols.code[start:end]
    names = {int(c): BY_CODE[int(c)].name for c in np.unique(code)}
    live = np.ones(len(ts), dtype=np.bool_)
    for c, name in names.items():
        previous = ev.last.get(name)
        if previous is not None:
            live &= ~((code == c) & (ts < previous[0]))
    state = _Stretch(ev, ctx, ts, value, code, live, names)
    taken = min(state.first_trip(), state.bucket_closes())
    if taken:
        state.take(taken, wall_us)
    return start + taken


MAX_US = 2**62
"""Later than any reading [µs]"""


class FeederBatch:
    """One feeder's readings of a batch in the order they are evaluated (by time, stable),
    as tuples for the reference path and as arrays for the vectorised one."""

    def __init__(self, readings: list[Reading], arrays: BatchArrays | None = None) -> None:
        """``arrays``: those of ``readings`` when already made (made here otherwise)."""
        if arrays is None:
            arrays = BatchArrays.of(readings)
        ts, values, codes = arrays.ts_us, arrays.value, arrays.channel.astype(np.int16)
        if len(ts) > 1 and bool((ts[1:] < ts[:-1]).any()):
            order = np.argsort(ts, kind="stable")
            readings = [readings[k] for k in order.tolist()]
            ts, values, codes = ts[order], values[order], codes[order]
        self.readings = readings
        self.ts: list[int] = ts.tolist()
        self.columns = Columns(ts, values, codes)

    def __len__(self) -> int:
        return len(self.readings)


def by_feeder(readings: Sequence[Reading],
              arrays: BatchArrays | None = None) -> dict[int, FeederBatch]:
    """The batch split by feeder, in the order feeders first appear; ``arrays``: those of
    ``readings`` when already made."""
    if not readings:
        return {}
    if arrays is None:
        arrays = BatchArrays.of(readings)
    one = int(arrays.feeder_id[0])
    if bool((arrays.feeder_id == one).all()):  # the usual batch: no sort to find that out
        return {one: FeederBatch(list(readings), arrays)}
    feeders, first = np.unique(arrays.feeder_id, return_index=True)
    out: dict[int, FeederBatch] = {}
    for feeder in feeders[np.argsort(first)].tolist():
        rows = np.flatnonzero(arrays.feeder_id == feeder)
        out[feeder] = FeederBatch([readings[i] for i in rows.tolist()], BatchArrays(
            arrays.feeder_id[rows], arrays.channel[rows], arrays.ts_us[rows],
            arrays.value[rows]))
    return out


def evaluate_batch(ev: Evaluator, timeline: Sequence[tuple[int, FeederContext]],
                   calibrations: list[Calibration], batch: FeederBatch, wall_us: int,
                   on_outcome: Callable[[Outcome], None], on_learned: Callable[[Learned], None],
                   *, vectorised: bool = True) -> None:
    """Step the evaluator through a feeder's batch: each reading with the context of its
    time (``timeline``: (from [µs], context)) and the calibrations in force by then; every
    outcome and everything learned handed on in order. ``vectorised``: take the quiet
    stretches at once (:func:`fast_forward`); False: every reading through
    :meth:`Evaluator.step`, the reference. Both give the same outcomes and state."""
    cols = batch.columns if vectorised else None
    pending = list(calibrations)
    segment, ctx, i, n = 0, timeline[0][1], 0, len(batch)
    while i < n:
        ts = batch.ts[i]
        while segment + 1 < len(timeline) and ts >= timeline[segment + 1][0]:
            segment += 1
            ctx = timeline[segment][1]
        while pending and ts >= pending[0].effective_us:
            ev.calibrate(pending.pop(0), ctx)
        if cols is not None and quiet(ev, ctx):
            bound = min(timeline[segment + 1][0] if segment + 1 < len(timeline) else MAX_US,
                        pending[0].effective_us if pending else MAX_US)
            end = int(np.searchsorted(cols.ts, bound, side="left"))
            taken = fast_forward(ev, ctx, cols, i, end, wall_us)
        else:
            taken = i
        if taken == i:
            reading = batch.readings[i]
            for outcome in ev.step(ctx, BY_CODE[reading.channel].name, ts, reading.value,
                                   wall_us):
                on_outcome(outcome)
            taken += 1
        if ev.learned:  # by a step, or by a calibration put in force before a stretch
            for item in ev.learned:
                on_learned(item)
            ev.learned.clear()
        i = taken


@cache
def _judged_codes(rule: str) -> Bools:
    """Indexed by channel code: whether a reading of that channel judges ``rule``."""
    out = np.zeros(max(BY_CODE) + 1, dtype=np.bool_)
    for code, channel in BY_CODE.items():
        plan = RULESET.plans.get(channel.name, RULESET.plan_clock)
        out[code] = any(step.rule == rule for step in plan)
    return out


def _ffill_index(mask: Bools) -> Ints:
    """For each position, the last position at or before it where ``mask`` holds (−1: none)."""
    index = np.where(mask, np.arange(len(mask), dtype=np.int64), -1)
    out: Ints = np.maximum.accumulate(index)
    return out


def _range_max(values: Floats, lo: Ints, hi: Ints) -> Floats:
    """max(values[lo[q] : hi[q] + 1]) for every query q (a sparse table: log n levels)."""
    levels = [values]
    while (2 << (len(levels) - 1)) <= len(values):
        half = 1 << (len(levels) - 1)
        prev = levels[-1]
        levels.append(np.maximum(prev[:-half], prev[half:]))
    length = hi - lo + 1
    level = np.floor(np.log2(length)).astype(np.int64)
    out = np.empty(len(lo), dtype=np.float64)
    for k in np.unique(level):
        sel = level == k
        table = levels[int(k)]
        out[sel] = np.maximum(table[lo[sel]], table[hi[sel] - (1 << int(k)) + 1])
    return out


class _Stretch:
    """The readings of a stretch and every rule's verdict at each of them."""

    def __init__(self, ev: Evaluator, ctx: FeederContext, ts: Ints, value: Floats,
                 code: npt.NDArray[np.int16], live: Bools, names: dict[int, str]) -> None:
        self.ev, self.ctx, self.ts, self.value, self.code = ev, ctx, ts, value, code
        self.live, self.names = live, names
        self.n = len(ts)
        self.of = {name: live & (code == c) for c, name in names.items()}
        """channel → its live readings"""
        running = np.maximum.accumulate(np.where(live, ts, ev.clock_us))
        self.clock: Ints = np.maximum(running, ev.clock_us)
        self._flat_since: dict[str, tuple[Ints, Bools]] = {}

    # ---------------------------------------------------------------- latest values

    def latest(self, channel: str) -> Floats:
        """The channel's latest value after each reading (NaN: none yet)."""
        previous = self.ev.last.get(channel)
        initial = np.nan if previous is None else previous[1]
        mask = self.of.get(channel)
        if mask is None:
            return np.full(self.n, initial)
        index = _ffill_index(mask)
        return np.where(index >= 0, self.value[np.maximum(index, 0)], initial)

    def flat_since(self, channel: str) -> tuple[Ints, Bools]:
        """Since when the channel's value has not changed, after each reading, and where that
        is known."""
        found = self._flat_since.get(channel)
        if found is None:
            found = self._flat_since[channel] = self._compute_flat_since(channel)
        return found

    def _compute_flat_since(self, channel: str) -> tuple[Ints, Bools]:
        before = self.ev.flat_since.get(channel)
        mask = self.of.get(channel)
        if mask is None:
            return (np.full(self.n, before or 0, dtype=np.int64),
                    np.full(self.n, before is not None))
        changed = self._changes(channel, mask)
        index = _ffill_index(changed)
        since = np.where(index >= 0, self.ts[np.maximum(index, 0)], before or 0)
        return since, (index >= 0) | (before is not None)

    def _changes(self, channel: str, mask: Bools) -> Bools:
        positions = np.flatnonzero(mask)
        out = np.zeros(self.n, dtype=np.bool_)
        if not len(positions):
            return out
        values = self.value[positions]
        previous = self.ev.last.get(channel)
        changed = np.empty(len(values), dtype=np.bool_)
        changed[1:] = values[1:] != values[:-1]
        changed[0] = previous is None or previous[1] != values[0]
        out[positions] = changed
        return out

    def window(self, channel: str) -> tuple[Floats, Bools]:
        """The blown-plug window's peak (its head) after each reading, and where it exists."""
        prior = self.ev.windows.get(channel) or []
        mask = self.of.get(channel)
        if mask is None or not mask.any():
            head = prior[0][1] if prior else np.nan
            return np.full(self.n, head), np.full(self.n, bool(prior))
        positions = np.flatnonzero(mask)
        times = np.concatenate([np.array([t for t, _ in prior], dtype=np.int64),
                                self.ts[positions]])
        values = np.concatenate([np.array([v for _, v in prior], dtype=np.float64),
                                 self.value[positions]])
        hi = np.arange(len(prior), len(times), dtype=np.int64)
        lo = np.searchsorted(times, self.ts[positions] - DIVE_WINDOW_US, side="left")
        peaks = _range_max(values, lo.astype(np.int64), hi)
        index = _ffill_index(mask)
        slot = np.zeros(self.n, dtype=np.int64)
        slot[positions] = np.arange(len(positions))
        head = prior[0][1] if prior else np.nan
        out = np.where(index >= 0, peaks[slot[np.maximum(index, 0)]], head)
        return out, (index >= 0) | bool(prior)

    # ------------------------------------------------------------------- verdicts

    def first_trip(self) -> int:
        """The first live reading at which a rule of the plan for its channel trips."""
        tripped = np.zeros(self.n, dtype=np.bool_)
        for rule, verdict in self._verdicts().items():
            tripped |= verdict & self._judged(rule)
        hits = np.flatnonzero(tripped & self.live)
        return int(hits[0]) if len(hits) else self.n

    def _judged(self, rule: str) -> Bools:
        judged: Bools = _judged_codes(rule)[self.code]
        return judged

    def _verdicts(self) -> dict[str, Bools]:
        ctx, ev, rules = self.ctx, self.ev, self.ctx.rules
        torque, pressure, speed = self.latest(TORQUE), self.latest(PRESSURE), self.latest(SPEED)
        nan = np.full(self.n, np.nan)
        peak = ctx.peak_ratio * np.maximum(pressure, 0.0) if ctx.peak_ratio is not None \
            else nan
        calibration = ev.calibration
        band = ev.limits(ctx) if calibration is not None else None
        expected = nan
        if calibration is not None and ctx.torque_per_pa is not None:
            with np.errstate(invalid="ignore"):
                expected = np.where(pressure > 0, calibration.k * ctx.torque_per_pa * pressure,
                                    np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            inferred = np.where((expected > 0) & ~np.isnan(peak) & ~np.isnan(torque),
                                peak * torque / expected, np.nan)
        running = np.isnan(speed) | (np.abs(speed) > RUNNING_FRACTION * ctx.rated_speed_rad_s)
        out: dict[str, Bools] = {}
        for name, rule in RULESET.rules.items():
            config = rules.get(name)
            if rule.judge is None or config is None or rule.clock != "event":
                continue
            judge = rule.judge
            if judge is torque_high:
                out[name] = _above(torque, config.limit * ctx.rated_torque_nm)
            elif judge is plug_pressure:
                out[name] = np.zeros(self.n, dtype=np.bool_) if ctx.max_plug_pressure_pa is None \
                    else _above(np.fmax(peak, inferred), config.limit * ctx.max_plug_pressure_pa)
            elif judge is torque_above_model:
                out[name] = np.zeros(self.n, dtype=np.bool_) if band is None \
                    else _above(torque, expected * band.upper)
            elif judge is torque_below_model:
                out[name] = np.zeros(self.n, dtype=np.bool_) if band is None \
                    else running & _below(torque, expected * band.lower)
            elif judge is plug_loose:
                if band is None:
                    out[name] = np.zeros(self.n, dtype=np.bool_)
                    continue
                fraction = min(config.limit, LOOSE_BELOW_BAND * band.lower)
                floor = np.maximum(fraction * peak, PLUG_MIN_RATIO * pressure)
                out[name] = running & _below(inferred, floor)
            elif judge is blown_plug:
                out[name] = self._blown(torque, pressure, config.limit)
            elif rule.watches is not None:
                out[name] = self._flat(rule.watches, config.limit)
            else:  # a judge the fast path does not know: every reading trips it
                out[name] = np.ones(self.n, dtype=np.bool_)
        return out

    def _blown(self, torque: Floats, pressure: Floats, limit: float) -> Bools:
        if self._no_dive(torque, limit):
            return np.zeros(self.n, dtype=np.bool_)
        torque_peak, has_torque = self.window(TORQUE)
        pressure_peak, has_pressure = self.window(PRESSURE)
        with np.errstate(invalid="ignore"):
            dive = (torque_peak > 0) & (torque < (1 - limit) * torque_peak)
            falling = (pressure_peak > 0) & (pressure < (1 - PRESSURE_FALL) * pressure_peak)
        result: Bools = has_torque & has_pressure & dive & falling
        return result

    def _no_dive(self, torque: Floats, limit: float) -> bool:
        """No reading can see a torque dive: none lies below (1 − limit) × the largest torque
        any window could hold (a bound on every window's peak; multiplying by the same
        non-negative factor keeps the order), so the windows need not be computed."""
        if not 1 - limit >= 0.0:
            return False
        prior = self.ev.windows.get(TORQUE) or []
        mask = self.of.get(TORQUE)
        largest = max([v for _, v in prior[:1]]
                      + ([float(self.value[mask].max())] if mask is not None and mask.any()
                         else []), default=np.nan)
        with np.errstate(invalid="ignore"):
            return not bool(np.any(torque < (1 - limit) * largest))

    def _flat(self, channel: str, limit: float) -> Bools:
        since, known = self.flat_since(channel)
        own = self.of.get(channel, np.zeros(self.n, dtype=np.bool_))
        with np.errstate(invalid="ignore"):
            skipped = ~own & (self.clock < since + limit * 1e6)
            flat = (self.clock - since) / 1e6 >= limit
        result: Bools = known & ~skipped & flat
        return result

    def bucket_closes(self) -> int:
        """The first torque or pressure reading that closes the band's bucket."""
        model = self.of.get(TORQUE, np.zeros(self.n, dtype=np.bool_)) | \
            self.of.get(PRESSURE, np.zeros(self.n, dtype=np.bool_))
        positions = np.flatnonzero(model)
        if not len(positions):
            return self.n
        first = int(self.ts[positions[0]])
        closes = _closing(positions, self.ts, self.ev.band_bucket, first, SMOOTH_US, self.n)
        if self.learns_calibration:
            closes = min(closes, _closing(positions, self.ts, self.ev.cal_bucket, first,
                                          CALIBRATION_BUCKET_US, self.n))
        return closes

    @property
    def learns_calibration(self) -> bool:
        """Readings go to the calibration from the first healthy seconds too."""
        return self.ev.calibration is None and bool(self.ctx.auto_calibrate_s)

    # ----------------------------------------------------------------------- take

    def take(self, m: int, wall_us: int) -> None:
        """Leave the evaluator as stepping readings 0 .. m − 1 one by one would."""
        ev, live = self.ev, self.live[:m]
        ts, value = self.ts[:m], self.value[:m]
        ev.late += int(m - np.count_nonzero(live))
        for name, full in self.of.items():
            mask = full[:m]
            positions = np.flatnonzero(mask)
            if not len(positions):
                continue
            since, _known = self.flat_since(name)
            last = int(positions[-1])
            ev.arrived_wall_us[name] = wall_us
            ev.flat_since[name] = int(since[last])
            ev.last[name] = (int(ts[last]), float(value[last]))
            if name in (TORQUE, PRESSURE):
                ev.windows[name] = self._final_window(name, positions)
        if live.any():
            ev.clock_us = max(ev.clock_us, int(ts[live].max()))
        self._take_speed(m)
        self._take_bucket(m)
        if live.any():
            ev._any_dq_changed = False
        ev.snap = None

    def _final_window(self, channel: str, positions: npt.NDArray[np.intp]) -> list[
            tuple[int, float]]:
        prior = self.ev.windows.get(channel) or []
        times = [t for t, _ in prior] + self.ts[positions].tolist()
        values = np.concatenate([np.array([v for _, v in prior], dtype=np.float64),
                                 self.value[positions]])
        later = np.empty(len(values))
        later[-1] = -np.inf
        later[:-1] = np.maximum.accumulate(values[::-1])[::-1][1:]
        horizon = times[-1] - DIVE_WINDOW_US
        keep = (values > later) & (np.asarray(times, dtype=np.int64) >= horizon)
        kept_values = values.tolist()
        return [(times[i], kept_values[i]) for i in np.flatnonzero(keep).tolist()]

    def _take_speed(self, m: int) -> None:
        mask = self.of.get(SPEED)
        if mask is None:
            return
        positions = np.flatnonzero(mask[:m])
        stopped = positions[np.abs(self.value[positions])
                            <= RUNNING_FRACTION * self.ctx.rated_speed_rad_s]
        if len(stopped):
            self.ev.quiet_until_us = max(self.ev.quiet_until_us,
                                         int(self.ts[stopped].max()) + STARTUP_US)

    def _take_bucket(self, m: int) -> None:
        torque = self.of.get(TORQUE, np.zeros(self.n, dtype=np.bool_))[:m]
        pressure = self.of.get(PRESSURE, np.zeros(self.n, dtype=np.bool_))[:m]
        positions = np.flatnonzero(torque | pressure)
        if not len(positions):
            return
        ev, first = self.ev, int(self.ts[positions[0]])
        if ev.band_bucket is None:
            ev.band_bucket = Bucket(first - first % SMOOTH_US)
        buckets = [ev.band_bucket]
        if self.learns_calibration:
            if ev.cal_bucket is None:
                ev.cal_bucket = Bucket(first - first % CALIBRATION_BUCKET_US)
            buckets.append(ev.cal_bucket)
        torque_values, pressure_values = self.value[:m][torque], self.value[:m][pressure]
        for bucket in buckets:
            bucket.torque_sum = _running_sum(bucket.torque_sum, torque_values)
            bucket.torque_n += len(torque_values)
            bucket.pressure_sum = _running_sum(bucket.pressure_sum, pressure_values)
            bucket.pressure_n += len(pressure_values)


def _closing(positions: npt.NDArray[np.intp], ts: Ints, bucket: Bucket | None, first: int,
             width_us: int, none: int) -> int:
    """The first of ``positions`` whose reading closes ``bucket`` (of ``width_us``; None: the
    first reading opens one); ``none`` if none does."""
    start = bucket.start_us if bucket is not None else first - first % width_us
    closing = positions[ts[positions] >= start + width_us]
    return int(closing[0]) if len(closing) else none


def _running_sum(start: float, values: Floats) -> float:
    """start + values[0] + values[1] + … left to right, as ``+=`` in a loop would."""
    if not len(values):
        return start
    return float(np.add.accumulate(np.concatenate(([start], values)))[-1])


def _above(value: Floats, limit: Any) -> Bools:
    """:func:`service.alarms.rules._above`'s verdict (NaN value or limit: not judged)."""
    with np.errstate(invalid="ignore"):
        result: Bools = np.isfinite(limit) & (value > limit)
    return result


def _below(value: Floats, limit: Any) -> Bools:
    with np.errstate(invalid="ignore"):
        result: Bools = np.isfinite(limit) & (value < limit)
    return result
