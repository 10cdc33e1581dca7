"""A feeder's rule state in event time: the latest readings, the debounced conditions, the
calibration and the learned band (pure; JSON-serialisable through :meth:`Evaluator.dump`).

:meth:`Evaluator.step` takes one reading and returns what changed; the calibration from the
first healthy seconds (``bands.auto_calibrate_s``) and the band (:mod:`service.alarms.band`)
are learned here too, from the same readings in the same order, so a replay at any speed and in
any batch size raises exactly what live traffic would. What the engine must store as a result
(a calibration, a new band) is queued in :attr:`Evaluator.learned`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from service.alarms.band import (
    CALIBRATION_BUCKET_S,
    FEEDSTOCK_SETTLE_S,
    SMOOTH_US,
    STARTUP_S,
    BandLearner,
    Bucket,
    Fit,
    Limits,
    band_limits,
    fit_ratios,
)
from service.alarms.debounce import debounce, wanted
from service.alarms.rules import (
    DIVE_WINDOW_S,
    PRESSURE,
    RULESET,
    RUNNING_FRACTION,
    SPEED,
    TORQUE,
    FeederContext,
    Judgement,
    Outcome,
    RuleConfig,
    RuleSet,
    Snapshot,
)

MODEL_INPUTS = frozenset({TORQUE, PRESSURE, SPEED})
CALIBRATION_BUCKET_US = int(CALIBRATION_BUCKET_S * 1e6)
BAND_RECORD_STEP = 0.01
"""A learned band is recorded in its history when a bound moves by this much (of k) [-]"""
ABOVE, BELOW = "seizure_torque_above_model", "blowback_torque_below_model"


class RuleError(Exception):
    """A rule's judge raised: names the rule (the engine logs it and raises
    ``dq_alarms_not_evaluated``)."""

    def __init__(self, rule: str, error: BaseException) -> None:
        super().__init__(f"rule {rule} raised {type(error).__name__}: {error}")
        self.rule = rule


@dataclass(frozen=True, slots=True)
class Calibration:
    """The calibration in force: a fit, from when it holds in event time."""

    k: float
    """Measured / model torque [-]"""
    spread: float
    """Spread relative to k [-]"""
    samples: int
    effective_us: int
    """Event time from which it holds [µs]"""
    source_id: int | None = None
    """Its row in ``calibrations`` (None until stored)"""

    def dump(self) -> list[float | int | None]:
        return [self.k, self.spread, self.samples, self.effective_us, self.source_id]

    @classmethod
    def load(cls, data: list[Any] | None) -> Calibration | None:
        if not data:
            return None
        return cls(float(data[0]), float(data[1]), int(data[2]), int(data[3]),
                   None if data[4] is None else int(data[4]))


@dataclass(frozen=True, slots=True)
class Learned:
    """Something learned in event time that the engine stores: a calibration from the first
    healthy seconds, or a band worth recording in its history."""

    kind: str
    """``calibration`` or ``band``"""
    at_us: int
    """Event time it holds from [µs]"""
    fit: Fit | None = None
    start_us: int | None = None
    """Calibration window [µs]"""
    end_us: int | None = None
    band: Limits | None = None


@dataclass
class Evaluator:
    """Per-feeder rule state (see the module docstring)."""

    clock_us: int = 0
    last: dict[str, tuple[int, float]] = field(default_factory=dict)
    """channel → (time [µs], value) of its newest reading"""
    windows: dict[str, list[tuple[int, float]]] = field(default_factory=dict)
    """channel → recent (time, value) pairs for the blown-plug window"""
    flat_since: dict[str, int] = field(default_factory=dict)
    """channel → since when its value has not changed [µs]"""
    arrived_wall_us: dict[str, int] = field(default_factory=dict)
    """channel → wall-clock time its newest reading arrived [µs]"""
    active: dict[str, bool] = field(default_factory=dict)
    """rule → debounced condition"""
    pending_us: dict[str, int] = field(default_factory=dict)
    """rule → since when the raw verdict has disagreed with the debounced condition [µs]"""
    suppressed: dict[str, bool] = field(default_factory=dict)
    late: int = 0
    """Late readings seen (stored, not evaluated)"""
    calibration: Calibration | None = None
    auto_ratios: list[float] = field(default_factory=list)
    """Bucket ratios collected for the calibration from the first healthy seconds"""
    auto_start_us: int | None = None
    cal_bucket: Bucket | None = None
    band_bucket: Bucket | None = None
    quiet_until_us: int = 0
    """No bucket starting before this is offered to the band (the screw stopped or started)"""
    disturbed_us: int = -1
    """Last event time a process alarm was active, pending or changed [µs]"""
    recorded: Limits | None = None
    """The band last queued for the history"""
    learner: BandLearner = field(default_factory=BandLearner)
    learner_changed: bool = False
    """The learner changed since it was loaded (the engine stores it only then)"""
    learned: list[Learned] = field(default_factory=list)
    """Queued for the engine to store (not part of the state)"""
    snap: Snapshot | None = None
    """The derived quantities at the current evaluation (computed once, read by every rule)"""
    _any_dq_changed: bool = True
    _limits_key: tuple[Any, ...] | None = None
    _limits: Limits | None = None

    # ------------------------------------------------------------------------ state

    def dump(self) -> dict[str, Any]:
        """The state, without the band's history (:meth:`dump_learner`, stored apart)."""
        return {"clock_us": self.clock_us, "last": self.last, "windows": self.windows,
                "flat_since": self.flat_since, "arrived_wall_us": self.arrived_wall_us,
                "active": self.active, "pending_us": self.pending_us,
                "suppressed": self.suppressed, "late": self.late,
                "calibration": self.calibration.dump() if self.calibration else None,
                "auto_ratios": self.auto_ratios, "auto_start_us": self.auto_start_us,
                "cal_bucket": self.cal_bucket.dump() if self.cal_bucket else None,
                "band_bucket": self.band_bucket.dump() if self.band_bucket else None,
                "quiet_until_us": self.quiet_until_us, "disturbed_us": self.disturbed_us,
                "recorded": [self.recorded.lower, self.recorded.upper, self.recorded.mode]
                if self.recorded else None}

    def dump_learner(self) -> dict[str, Any]:
        return self.learner.dump()

    @classmethod
    def load(cls, data: Mapping[str, Any] | None,
             learner: Mapping[str, Any] | None = None) -> Evaluator:
        out = cls(learner=BandLearner.load(learner))
        if not data:
            return out
        out.clock_us = int(data["clock_us"])
        out.last = {k: (int(v[0]), float(v[1])) for k, v in data["last"].items()}
        out.windows = {k: [(int(t), float(x)) for t, x in v] for k, v in data["windows"].items()}
        out.flat_since = {k: int(v) for k, v in data["flat_since"].items()}
        out.arrived_wall_us = {k: int(v) for k, v in data["arrived_wall_us"].items()}
        out.active, out.pending_us = dict(data["active"]), dict(data["pending_us"])
        out.suppressed, out.late = dict(data["suppressed"]), int(data["late"])
        out.calibration = Calibration.load(data.get("calibration"))
        out.auto_ratios = [float(r) for r in data.get("auto_ratios") or []]
        out.auto_start_us = data.get("auto_start_us")
        out.cal_bucket = Bucket.load(data["cal_bucket"]) if data.get("cal_bucket") else None
        out.band_bucket = Bucket.load(data["band_bucket"]) if data.get("band_bucket") else None
        out.quiet_until_us = int(data.get("quiet_until_us", 0))
        out.disturbed_us = int(data.get("disturbed_us", -1))
        recorded = data.get("recorded")
        out.recorded = Limits(float(recorded[0]), float(recorded[1]), str(recorded[2])) \
            if recorded else None
        return out

    # ----------------------------------------------------------------------- readings

    def step(self, ctx: FeederContext, channel: str, ts_us: int, value: float,
             wall_us: int) -> list[Outcome]:
        """Take one reading (in event time; ``wall_us`` when it arrived) and return what
        changed."""
        previous = self.last.get(channel)
        if previous is not None and ts_us < previous[0]:
            self.late += 1
            return []
        self.arrived_wall_us[channel] = wall_us
        ruleset = ctx.ruleset or RULESET
        stale = ruleset.stale_of.get(channel)
        outcomes = self._arrived(ctx, stale, wall_us) if stale and self.active.get(stale) \
            else []
        if previous is None or previous[1] != value:
            self.flat_since[channel] = ts_us
        self.last[channel] = (ts_us, value)
        if ts_us > self.clock_us:
            self.clock_us = ts_us
        if channel in MODEL_INPUTS:
            if channel != SPEED:
                _slide_max(self.windows.setdefault(channel, []), ts_us, value)
            self._learn(ctx, channel, ts_us, value)
        return outcomes + self.evaluate(ctx, channel) if outcomes else \
            self.evaluate(ctx, channel)

    def evaluate(self, ctx: FeederContext, channel: str | None = None) -> list[Outcome]:
        """Judge the rules that depend on ``channel`` (all when None) at the event clock."""
        ruleset = ctx.ruleset or RULESET
        plan = ruleset.plans.get(channel, ruleset.plan_clock) if channel else ruleset.plan_all
        self.snap = Snapshot.of(self, ctx) if channel in MODEL_INPUTS or not channel else None
        outcomes = self._suppressions(ctx, self.clock_us) if self._any_dq_changed else []
        self._any_dq_changed = False
        active, suppressed, rules = self.active, self.suppressed, ctx.rules
        for rule, judge, watched in plan:
            config = rules[rule]
            if watched is not None and watched != channel and not active.get(rule, False):
                # a flat-line verdict changes only on its own channel or past its deadline
                since = self.flat_since.get(watched)
                if since is None or self.clock_us < since + config.limit * 1e6:
                    continue
            if suppressed.get(rule, False):
                continue
            try:
                judgement = judge(self, ctx, config)
            except Exception as error:
                raise RuleError(rule, error) from error
            if not judgement.tripped and not active.get(rule, False):
                # the common case, what debounce() does for it: an inactive alarm not
                # tripped has nothing pending
                if rule in self.pending_us:
                    del self.pending_us[rule]
                continue
            outcome = self._debounce(ruleset, rule, config, judgement, self.clock_us)
            if outcome is not None:
                outcomes.append(outcome)
                if watched is not None:
                    outcomes += self._suppressions(ctx, self.clock_us)
        return outcomes

    def check_stale(self, ctx: FeederContext, wall_us: int) -> list[Outcome]:
        """Staleness, judged by the wall clock (no reading has to arrive for it); an activation
        is stamped at its deadline (its cause), the suppressions it causes with it."""
        outcomes: list[Outcome] = []
        for rule in (ctx.ruleset or RULESET).wall_rules:
            config = ctx.rules.get(rule.name)
            arrived = self.arrived_wall_us.get(rule.watches or "")
            if config is None or arrived is None:
                continue
            age_s = (wall_us - arrived) / 1e6
            stale = age_s > config.limit
            if stale == self.active.get(rule.name, False):
                continue
            at_us = arrived + int(config.limit * 1e6) if stale else wall_us
            self.active[rule.name] = stale
            outcomes.append(Outcome(rule.name, "condition", stale, at_us, age_s, config.limit,
                                    f"no {rule.watches} reading for {age_s:.0f} s (limit "
                                    f"{config.limit:g} s)"))
            outcomes += self._suppressions(ctx, at_us)
        return outcomes

    def _arrived(self, ctx: FeederContext, stale: str, wall_us: int) -> list[Outcome]:
        """A reading arrived on a stale channel: it is stale no more (wall clock)."""
        self.active[stale] = False
        return [Outcome(stale, "condition", False, wall_us, 0.0, ctx.rules[stale].limit,
                        "readings arrive again"), *self._suppressions(ctx, wall_us)]

    # ---------------------------------------------------------------------- debounce

    def _debounce(self, ruleset: RuleSet, rule: str, config: RuleConfig, j: Judgement,
                  now_us: int) -> Outcome | None:
        active = self.active.get(rule, False)
        wants = wanted(active, j.tripped, j.cleared)
        if wants is None or wants == active:
            if rule in self.pending_us:
                del self.pending_us[rule]
            return None
        now_active, since = debounce(active, self.pending_us.get(rule), wants, now_us,
                                     config.on_delay_s, config.off_delay_s)
        process = rule in ruleset.process_rules
        if process:
            self.disturbed_us = now_us
        if now_active == active:
            self.pending_us[rule] = since  # type: ignore[assignment]  # pending: not None
            return None
        self.pending_us.pop(rule, None)
        self.active[rule] = now_active
        if process and now_active:
            self.learner.purge()
        return Outcome(rule, "condition", now_active, now_us, j.value, j.limit, j.message)

    def _suppressions(self, ctx: FeederContext, at_us: int) -> list[Outcome]:
        ruleset = ctx.ruleset or RULESET
        bad = [r for r in ruleset.suppressors if self.active.get(r, False)]
        outcomes = []
        now = bool(bad)
        for rule in ruleset.model_rules:
            if rule not in ctx.rules or now == self.suppressed.get(rule, False):
                continue
            self.suppressed[rule] = now
            self.pending_us.pop(rule, None)
            reason = (f"suppressed by design: model input bad ({', '.join(bad)})" if now
                      else "model inputs good again")
            outcomes.append(Outcome(rule, "suppression", now, at_us, None, None, reason))
        return outcomes

    # -------------------------------------------------------------- calibration, band

    def calibrate(self, calibration: Calibration, ctx: FeederContext) -> None:
        """Put a calibration in force now (the engine's: one posted through the API, at its
        effective time); the band it gives is queued for the history."""
        self.calibration = calibration
        self.auto_ratios, self.auto_start_us, self.cal_bucket = [], None, None
        self.recorded = None
        self._queue_band(ctx)

    def limits(self, ctx: FeederContext) -> Limits:
        """The band in force relative to k (the calibration must exist)."""
        calibration = self.calibration
        assert calibration is not None
        key, learner = self._limits_key, self.learner
        if (key is None or key[0] != learner.version or key[1] is not calibration
                or key[2] is not ctx or self._limits is None):
            above, below = ctx.rules.get(ABOVE), ctx.rules.get(BELOW)
            self._limits = band_limits(learner.stats, calibration.k, calibration.spread,
                                       above.limit if above else 0.0,
                                       below.limit if below else 0.0, frozen=learner.frozen,
                                       override=learner.override)
            self._limits_key = (learner.version, calibration, ctx)
        return self._limits

    def _learn(self, ctx: FeederContext, channel: str, ts_us: int, value: float) -> None:
        if channel == SPEED:
            if abs(value) <= RUNNING_FRACTION * ctx.rated_speed_rad_s:
                # stopped: nothing until STARTUP_S after it runs again
                self.quiet_until_us = max(self.quiet_until_us, ts_us + int(STARTUP_S * 1e6))
            return
        bucket = self.band_bucket
        if bucket is None or ts_us >= bucket.start_us + SMOOTH_US:
            if bucket is not None:
                self._close_band_bucket(ctx, bucket)
            bucket = self.band_bucket = Bucket(ts_us - ts_us % SMOOTH_US)
        bucket.add(channel == TORQUE, value)
        if self.calibration is None and ctx.auto_calibrate_s:
            self._auto_calibrate(ctx, channel, ts_us, value)

    def _close_band_bucket(self, ctx: FeederContext, bucket: Bucket) -> None:
        calibration = self.calibration
        if calibration is None:
            return
        ratio = bucket.ratio(ctx.torque_per_pa)
        if ratio is not None and self._clean(ctx, bucket.start_us):
            limits = self.limits(ctx)
            if limits.lower * calibration.k <= ratio <= limits.upper * calibration.k:
                self.learner.offer(bucket.start_us, ratio)
                self.learner_changed = True
        if self.learner.advance(self.clock_us, ratio):
            self.learner_changed = True
            self._queue_band(ctx)

    def _clean(self, ctx: FeederContext, start_us: int) -> bool:
        """A bucket the band may learn from: running since before it started, no feedstock
        change just before, no process alarm active, pending or changed in it, nothing
        suppressed."""
        if start_us < self.quiet_until_us or start_us <= self.disturbed_us:
            return False
        if ctx.feedstock_since_us is not None and \
                start_us < ctx.feedstock_since_us + FEEDSTOCK_SETTLE_S * 1e6:
            return False
        ruleset = ctx.ruleset or RULESET
        if any(self.active.get(r) for r in ruleset.process_rules):
            return False
        return not any(self.suppressed.values())

    def _queue_band(self, ctx: FeederContext) -> None:
        """Queue the band for its history if it moved enough since the last one queued."""
        if self.calibration is None:
            return
        band, last = self.limits(ctx), self.recorded
        if last is None or band.mode != last.mode or \
                max(abs(band.lower - last.lower), abs(band.upper - last.upper)) \
                >= BAND_RECORD_STEP:
            self.recorded = band
            self.learned.append(Learned("band", self.clock_us, band=band))

    def _auto_calibrate(self, ctx: FeederContext, channel: str, ts_us: int,
                        value: float) -> None:
        bucket = self.cal_bucket
        if bucket is None or ts_us >= bucket.start_us + CALIBRATION_BUCKET_US:
            if bucket is not None:
                self._close_calibration_bucket(ctx, bucket)
                if self.calibration is not None:
                    return
            bucket = self.cal_bucket = Bucket(ts_us - ts_us % CALIBRATION_BUCKET_US)
        bucket.add(channel == TORQUE, value)

    def _close_calibration_bucket(self, ctx: FeederContext, bucket: Bucket) -> None:
        ratio = bucket.ratio(ctx.torque_per_pa)
        if ratio is None or bucket.start_us < self.quiet_until_us:
            return
        if self.auto_start_us is None:
            self.auto_start_us = bucket.start_us
        self.auto_ratios.append(ratio)
        end_us = bucket.start_us + CALIBRATION_BUCKET_US
        if ctx.auto_calibrate_s is None or \
                end_us - self.auto_start_us < ctx.auto_calibrate_s * 1e6:
            return
        fit = fit_ratios(self.auto_ratios)
        if fit is None:
            return
        self.learned.append(Learned("calibration", self.clock_us, fit=fit,
                                    start_us=self.auto_start_us, end_us=end_us))
        self.calibrate(Calibration(fit.k, fit.spread, fit.samples, self.clock_us), ctx)

    def value(self, channel: str) -> float | None:
        point = self.last.get(channel)
        return point[1] if point else None


def _slide_max(window: list[tuple[int, float]], ts_us: int, value: float) -> None:
    """Keep ``window`` a decreasing deque of (time, value): its head is the maximum of the
    last DIVE_WINDOW_S (amortised O(1) per reading)."""
    while window and window[-1][1] <= value:
        window.pop()
    window.append((ts_us, value))
    horizon = ts_us - int(DIVE_WINDOW_S * 1e6)
    while window[0][0] < horizon:
        window.pop(0)
