"""Alarm rules: pure functions of (rule config, rule state, readings in event time, the model).

Each rule judges a condition from the latest value of every channel at the feeder's event clock
(the newest reading time seen), with on-delay, off-delay and deadband applied in event time, so a
replay at any speed raises exactly what live traffic would. A reading older than the last one of
its channel is *late*: it is stored, but it moves no rule (rules never rewrite the past).
Staleness alone is judged by the wall clock (:meth:`Evaluator.check_stale`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

TORQUE = "screw_torque_nm"
PRESSURE = "reactor_pressure_pa"
SPEED = "screw_speed_rad_s"
PLUG = "plug_pressure_pa"


@dataclass(frozen=True, slots=True)
class RuleConfig:
    """How one rule alarms (all times in event time)."""

    title: str
    category: str
    """seizure, blowback or data_quality"""
    priority: str
    """critical, high, medium or low"""
    on_delay_s: float
    """The condition must hold this long before the alarm activates [s]"""
    off_delay_s: float
    """The condition must be gone this long before the alarm returns to normal [s]"""
    deadband: float
    """Fraction of the limit the value must come back by before the alarm can clear [-]"""
    re_alarm_s: float
    """An acknowledged alarm still active after this long annunciates again; 0 = never [s]"""
    limit: float
    """The rule's main parameter (its meaning is in :data:`DEFAULT_RULES`)"""


DEFAULT_RULES: dict[str, RuleConfig] = {
    # limit: fraction of the drive's rated screw torque
    "seizure_torque_high": RuleConfig("Screw torque high", "seizure", "high", 2.0, 5.0, 0.05,
                                      600.0, 0.80),
    "seizure_torque_high_high": RuleConfig("Screw torque high-high", "seizure", "critical", 0.5,
                                           5.0, 0.03, 300.0, 0.95),
    # limit: fraction of the feeder's maximum plug pressure
    "seizure_plug_pressure": RuleConfig("Plug pressure above maximum", "seizure", "high", 2.0,
                                        5.0, 0.05, 600.0, 1.0),
    # limit: band floor, the smallest half-width of the calibrated band (fraction of expected)
    "seizure_torque_above_model": RuleConfig("Torque above calibrated model", "seizure",
                                             "medium", 10.0, 10.0, 0.02, 1800.0, 0.15),
    # limit: floor of torque-inferred plug pressure as a fraction of the predicted
    "blowback_plug_loose": RuleConfig("Plug too loose", "blowback", "high", 5.0, 5.0, 0.05,
                                      600.0, 0.5),
    "blowback_torque_below_model": RuleConfig("Torque below calibrated model", "blowback",
                                              "medium", 10.0, 10.0, 0.02, 1800.0, 0.15),
    # limit: fraction the torque must dive by within the window (with reactor pressure falling)
    "blowback_blown_plug": RuleConfig("Blown plug", "blowback", "critical", 0.0, 30.0, 0.0,
                                      300.0, 0.5),
    # limit: seconds a channel may read exactly the same value (flat line)
    "dq_flatline_screw_torque_nm": RuleConfig("Screw torque flat-lined", "data_quality", "low",
                                              0.0, 0.0, 0.0, 0.0, 30.0),
    "dq_flatline_reactor_pressure_pa": RuleConfig("Reactor pressure flat-lined", "data_quality",
                                                  "low", 0.0, 0.0, 0.0, 0.0, 30.0),
    # limit: seconds without a new reading, by the wall clock
    "dq_stale_screw_torque_nm": RuleConfig("Screw torque stale", "data_quality", "low", 0.0, 0.0,
                                           0.0, 0.0, 30.0),
    "dq_stale_reactor_pressure_pa": RuleConfig("Reactor pressure stale", "data_quality", "low",
                                               0.0, 0.0, 0.0, 0.0, 30.0),
}

MODEL_RULES = ("seizure_plug_pressure", "seizure_torque_above_model", "blowback_plug_loose",
               "blowback_torque_below_model")
"""Rules that use the model; suppressed by design while a model input's data is bad"""
BAND_Z = 3.0
"""Half-width of the calibrated band in calibration spreads [-]"""
PLUG_MIN_RATIO = 1.2
"""Torque-inferred plug pressure must exceed this × reactor pressure to seal [-]"""
RUNNING_FRACTION = 0.1
"""The screw counts as running above this fraction of its rated speed [-]"""
DIVE_WINDOW_S = 5.0
"""Window for the blown-plug torque dive and reactor-pressure fall [s]"""
PRESSURE_FALL = 0.1
"""Fractional reactor-pressure fall that, with a torque dive, means a blown plug [-]"""


def rule_configs(overrides: Mapping[str, Any] | None) -> dict[str, RuleConfig]:
    """Defaults merged with a feeder's ``bands["rules"]`` overrides (field by field)."""
    merged = dict(DEFAULT_RULES)
    for name, changes in ((overrides or {}).get("rules") or {}).items():
        if name in merged and isinstance(changes, Mapping):
            known = {k: v for k, v in changes.items() if k in RuleConfig.__dataclass_fields__}
            merged[name] = replace(merged[name], **known)
    return merged


@dataclass(frozen=True, slots=True)
class FeederContext:
    """What the rules need to know about a feeder besides its readings."""

    rated_torque_nm: float
    """Motor rated torque × gear ratio × efficiency [N·m]"""
    rated_speed_rad_s: float
    """Rated screw speed [rad/s]"""
    max_plug_pressure_pa: float | None
    """Plug pressure limit [Pa]"""
    torque_per_pa: float | None
    """Model torque per pascal of reactor pressure for the current feedstock [N·m/Pa]"""
    peak_ratio: float | None
    """Model peak plug pressure per pascal of reactor pressure [-]"""
    k: float | None
    """Calibration: measured / model torque [-]"""
    spread: float | None
    """Calibration spread, relative to k [-]"""
    rules: dict[str, RuleConfig]


@dataclass(frozen=True, slots=True)
class Outcome:
    """A rule's debounced condition changed, or its suppression did."""

    rule: str
    kind: str
    """``condition`` or ``suppression``"""
    active: bool
    at_us: int
    value: float | None
    limit: float | None
    message: str


@dataclass(slots=True)
class Judgement:
    """A rule's raw verdict at one instant: value against limit (None: cannot judge).

    The message is formatted only when the verdict changes an alarm (``what`` and ``unit``
    name the value; ``text`` overrides them).
    """

    tripped: bool | None
    cleared: bool | None
    value: float | None = None
    limit: float | None = None
    what: str = ""
    unit: str = ""
    text: str = ""

    @property
    def message(self) -> str:
        if self.text or self.value is None or self.limit is None:
            return self.text
        return f"{self.what} {self.value:.4g} {self.unit} against limit {self.limit:.4g}"


@dataclass
class Evaluator:
    """Per-feeder rule state, JSON-serialisable through :meth:`dump` / :meth:`load`."""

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
    _any_dq_changed: bool = True
    snap: Snapshot | None = None
    """The derived quantities at the current evaluation (computed once, read by every rule)"""

    def dump(self) -> dict[str, Any]:
        return {"clock_us": self.clock_us, "last": self.last, "windows": self.windows,
                "flat_since": self.flat_since, "arrived_wall_us": self.arrived_wall_us,
                "active": self.active, "pending_us": self.pending_us,
                "suppressed": self.suppressed, "late": self.late}

    @classmethod
    def load(cls, data: Mapping[str, Any] | None) -> Evaluator:
        if not data:
            return cls()
        return cls(clock_us=int(data["clock_us"]),
                   last={k: (int(v[0]), float(v[1])) for k, v in data["last"].items()},
                   windows={k: [(int(t), float(x)) for t, x in v]
                            for k, v in data["windows"].items()},
                   flat_since={k: int(v) for k, v in data["flat_since"].items()},
                   arrived_wall_us={k: int(v) for k, v in data["arrived_wall_us"].items()},
                   active=dict(data["active"]), pending_us=dict(data["pending_us"]),
                   suppressed=dict(data["suppressed"]), late=int(data["late"]))

    # ------------------------------------------------------------------------ readings

    def step(self, ctx: FeederContext, channel: str, ts_us: int, value: float,
             wall_us: int) -> list[Outcome]:
        """Take one reading (in event time) and return what changed."""
        previous = self.last.get(channel)
        if previous is not None and ts_us < previous[0]:
            self.late += 1
            return []
        self.arrived_wall_us[channel] = wall_us
        if previous is None or previous[1] != value:
            self.flat_since[channel] = ts_us
        self.last[channel] = (ts_us, value)
        if channel in (TORQUE, PRESSURE):
            _slide_max(self.windows.setdefault(channel, []), ts_us, value)
        self.clock_us = max(self.clock_us, ts_us)
        return self.evaluate(ctx, channel)

    def evaluate(self, ctx: FeederContext, channel: str | None = None) -> list[Outcome]:
        """Judge the rules that depend on ``channel`` (all when None) at the event clock."""
        plan = PLANS.get(channel, PLAN_CLOCK) if channel else PLAN_ALL
        self.snap = Snapshot.of(self, ctx) if channel in MODEL_INPUTS or not channel else None
        outcomes = self._suppressions(ctx) if self._any_dq_changed else []
        self._any_dq_changed = False
        active, suppressed, rules = self.active, self.suppressed, ctx.rules
        for rule, judge, watched in plan:
            if watched is not None and watched != channel and not active.get(rule, False):
                # a flat-line verdict changes only on its own channel or past its deadline
                since = self.flat_since.get(watched)
                if since is None or self.clock_us < since + rules[rule].limit * 1e6:
                    continue
            if suppressed.get(rule, False):
                continue
            outcome = self._debounce(rule, rules[rule], judge(self, ctx))
            if outcome is not None:
                outcomes.append(outcome)
                if watched is not None:
                    outcomes += self._suppressions(ctx)
        return outcomes

    def check_stale(self, ctx: FeederContext, wall_us: int) -> list[Outcome]:
        """Staleness, judged by the wall clock (no reading has to arrive for it)."""
        outcomes = []
        for channel in (TORQUE, PRESSURE):
            rule = f"dq_stale_{channel}"
            config = ctx.rules.get(rule)
            arrived = self.arrived_wall_us.get(channel)
            if config is None or arrived is None:
                continue
            age_s = (wall_us - arrived) / 1e6
            stale = age_s > config.limit
            if stale != self.active.get(rule, False):
                self.active[rule] = stale
                outcomes.append(Outcome(rule, "condition", stale, wall_us, age_s, config.limit,
                                        f"no {channel} reading for {age_s:.0f} s (limit "
                                        f"{config.limit:g} s)"))
        return outcomes + self._suppressions(ctx)

    # -------------------------------------------------------------------------- helpers

    def _debounce(self, rule: str, config: RuleConfig, j: Judgement) -> Outcome | None:
        active = self.active.get(rule, False)
        verdict = j.tripped if not active else (not j.cleared if j.cleared is not None else None)
        if verdict is None or verdict == active:
            if rule in self.pending_us:
                del self.pending_us[rule]
            return None
        since = self.pending_us.setdefault(rule, self.clock_us)
        delay_s = config.on_delay_s if verdict else config.off_delay_s
        if self.clock_us - since < delay_s * 1e6:
            return None
        self.pending_us.pop(rule, None)
        self.active[rule] = verdict
        return Outcome(rule, "condition", verdict, self.clock_us, j.value, j.limit, j.message)

    def _suppressions(self, ctx: FeederContext) -> list[Outcome]:
        bad = [r for r in ("dq_flatline_screw_torque_nm", "dq_flatline_reactor_pressure_pa",
                           "dq_stale_screw_torque_nm", "dq_stale_reactor_pressure_pa")
               if self.active.get(r, False)]
        outcomes = []
        for rule in MODEL_RULES:
            if rule not in ctx.rules:
                continue
            now = bool(bad)
            if now != self.suppressed.get(rule, False):
                self.suppressed[rule] = now
                self.pending_us.pop(rule, None)
                reason = (f"suppressed by design: model input bad ({', '.join(bad)})" if now
                          else "model inputs good again")
                outcomes.append(Outcome(rule, "suppression", now, self.clock_us, None, None,
                                        reason))
        return outcomes

    def value(self, channel: str) -> float | None:
        point = self.last.get(channel)
        return point[1] if point else None

    def running(self, ctx: FeederContext) -> bool:
        speed = self.value(SPEED)
        return speed is None or abs(speed) > RUNNING_FRACTION * ctx.rated_speed_rad_s


# ---------------------------------------------------------------------------- the rules


def _slide_max(window: list[tuple[int, float]], ts_us: int, value: float) -> None:
    """Keep ``window`` a decreasing deque of (time, value): its head is the maximum of the
    last DIVE_WINDOW_S (amortised O(1) per reading)."""
    while window and window[-1][1] <= value:
        window.pop()
    window.append((ts_us, value))
    horizon = ts_us - int(DIVE_WINDOW_S * 1e6)
    while window[0][0] < horizon:
        window.pop(0)


def _above(value: float | None, limit: float | None, deadband: float, what: str,
           unit: str) -> Judgement:
    if value is None or limit is None or not math.isfinite(limit):
        return Judgement(None, None)
    return Judgement(value > limit, value < limit * (1.0 - deadband), value, limit, what, unit)


def _below(value: float | None, limit: float | None, deadband: float, what: str,
           unit: str) -> Judgement:
    if value is None or limit is None or not math.isfinite(limit):
        return Judgement(None, None)
    return Judgement(value < limit, value > limit * (1.0 + deadband), value, limit, what, unit)


def torque_high(rule: str) -> Any:
    def judge(s: Evaluator, ctx: FeederContext) -> Judgement:
        config = ctx.rules[rule]
        return _above(_snap(s, ctx).torque_nm, config.limit * ctx.rated_torque_nm, config.deadband,
                      "screw torque", "N·m")

    return judge


class Snapshot(NamedTuple):
    """The values every model rule reads, at one instant of the event clock (a tuple: one is
    made per reading)."""

    torque_nm: float | None
    pressure_pa: float | None
    expected_nm: float | None
    """k × model torque per Pa × reactor pressure [N·m], None without a calibration"""
    peak_pa: float | None
    """Model peak plug pressure at this reactor pressure [Pa]"""
    inferred_pa: float | None
    """Torque-inferred plug pressure: model peak × measured / expected torque [Pa]"""
    running: bool

    @classmethod
    def of(cls, s: Evaluator, ctx: FeederContext) -> Snapshot:
        t, p, w = s.last.get(TORQUE), s.last.get(PRESSURE), s.last.get(SPEED)
        torque, pressure = (t[1] if t else None), (p[1] if p else None)
        expected = peak = inferred = None
        if pressure is not None:
            if ctx.peak_ratio is not None:
                peak = ctx.peak_ratio * max(pressure, 0.0)
            if ctx.k is not None and ctx.torque_per_pa is not None and pressure > 0:
                expected = ctx.k * ctx.torque_per_pa * pressure
        if expected is not None and peak is not None and torque is not None and expected > 0:
            inferred = peak * torque / expected
        running = w is None or abs(w[1]) > RUNNING_FRACTION * ctx.rated_speed_rad_s
        return cls(torque, pressure, expected, peak, inferred, running)


def _snap(s: Evaluator, ctx: FeederContext) -> Snapshot:
    return s.snap if s.snap is not None else Snapshot.of(s, ctx)


def expected_torque(s: Evaluator, ctx: FeederContext) -> float | None:
    """k × model torque per Pa × reactor pressure [N·m], or None without a calibration."""
    return _snap(s, ctx).expected_nm


def predicted_peak(s: Evaluator, ctx: FeederContext) -> float | None:
    return _snap(s, ctx).peak_pa


def inferred_peak(s: Evaluator, ctx: FeederContext) -> float | None:
    """Torque-inferred plug pressure: model peak × measured / expected torque [Pa]."""
    return _snap(s, ctx).inferred_pa


def half_band(ctx: FeederContext, rule: str) -> float:
    floor = ctx.rules[rule].limit
    return max(BAND_Z * (ctx.spread or 0.0), floor)


def plug_pressure(s: Evaluator, ctx: FeederContext) -> Judgement:
    config = ctx.rules["seizure_plug_pressure"]
    if ctx.max_plug_pressure_pa is None:
        return Judgement(None, None)
    snap = _snap(s, ctx)
    candidates = [v for v in (snap.peak_pa, snap.inferred_pa) if v is not None]
    value = max(candidates) if candidates else None
    return _above(value, config.limit * ctx.max_plug_pressure_pa, config.deadband,
                  "peak plug pressure", "Pa")


def torque_above_model(s: Evaluator, ctx: FeederContext) -> Judgement:
    snap = _snap(s, ctx)
    expected = snap.expected_nm
    if expected is None:
        return Judgement(None, None)
    rule = "seizure_torque_above_model"
    return _above(snap.torque_nm, expected * (1 + half_band(ctx, rule)),
                  ctx.rules[rule].deadband, "screw torque", "N·m (calibrated band top)")


def torque_below_model(s: Evaluator, ctx: FeederContext) -> Judgement:
    snap = _snap(s, ctx)
    expected = snap.expected_nm
    if expected is None:
        return Judgement(None, None)
    if not snap.running:
        return Judgement(False, True)
    rule = "blowback_torque_below_model"
    return _below(snap.torque_nm, expected * (1 - half_band(ctx, rule)),
                  ctx.rules[rule].deadband, "screw torque", "N·m (calibrated band bottom)")


def plug_loose(s: Evaluator, ctx: FeederContext) -> Judgement:
    snap = _snap(s, ctx)
    inferred, peak, pressure = snap.inferred_pa, snap.peak_pa, snap.pressure_pa
    if inferred is None or peak is None or pressure is None:
        return Judgement(None, None)
    if not snap.running:
        return Judgement(False, True)
    config = ctx.rules["blowback_plug_loose"]
    floor = max(config.limit * peak, PLUG_MIN_RATIO * pressure)
    return _below(inferred, floor, config.deadband, "torque-inferred plug pressure", "Pa")


def blown_plug(s: Evaluator, ctx: FeederContext) -> Judgement:
    config = ctx.rules["blowback_blown_plug"]
    torque, pressure = s.windows.get(TORQUE), s.windows.get(PRESSURE)
    if not torque or not pressure:
        return Judgement(None, None)
    # windows are monotone (sliding-maximum) deques: the first element is the window's peak
    torque_peak, pressure_peak = torque[0][1], pressure[0][1]
    torque_now, pressure_now = s.last[TORQUE][1], s.last[PRESSURE][1]
    dive = torque_peak > 0 and torque_now < (1 - config.limit) * torque_peak
    falling = pressure_peak > 0 and pressure_now < (1 - PRESSURE_FALL) * pressure_peak
    tripped = dive and falling
    if not tripped and not s.active.get("blowback_blown_plug", False):
        return Judgement(False, True)
    return Judgement(tripped, not tripped, torque_now, (1 - config.limit) * torque_peak,
                     text=f"torque dived to {torque_now:.4g} N·m from {torque_peak:.4g} N·m "
                     f"and reactor pressure fell to {pressure_now:.4g} Pa from "
                     f"{pressure_peak:.4g} Pa within {DIVE_WINDOW_S:g} s")


def flatline(channel: str) -> Any:
    def judge(s: Evaluator, ctx: FeederContext) -> Judgement:
        since = s.flat_since.get(channel)
        if since is None:
            return Judgement(None, None)
        config = ctx.rules[f"dq_flatline_{channel}"]
        age_s = (s.clock_us - since) / 1e6
        flat = age_s >= config.limit
        return Judgement(flat, not flat, age_s, config.limit, f"{channel} unchanged for",
                         "s")

    return judge


DEPENDS: dict[str, tuple[str, ...]] = {
    "seizure_torque_high": (TORQUE,),
    "seizure_torque_high_high": (TORQUE,),
    "seizure_plug_pressure": (TORQUE, PRESSURE),
    "seizure_torque_above_model": (TORQUE, PRESSURE),
    "blowback_plug_loose": (TORQUE, PRESSURE, SPEED),
    "blowback_torque_below_model": (TORQUE, PRESSURE, SPEED),
    "blowback_blown_plug": (TORQUE, PRESSURE),
}
"""Channels whose readings can change each rule's verdict; flat-line rules depend on the clock,
so every reading judges them"""

JUDGES: dict[str, Any] = {
    "seizure_torque_high": torque_high("seizure_torque_high"),
    "seizure_torque_high_high": torque_high("seizure_torque_high_high"),
    "seizure_plug_pressure": plug_pressure,
    "seizure_torque_above_model": torque_above_model,
    "blowback_plug_loose": plug_loose,
    "blowback_torque_below_model": torque_below_model,
    "blowback_blown_plug": blown_plug,
    "dq_flatline_screw_torque_nm": flatline(TORQUE),
    "dq_flatline_reactor_pressure_pa": flatline(PRESSURE),
}


FLATLINE = {f"dq_flatline_{c}": c for c in (TORQUE, PRESSURE)}
MODEL_INPUTS = frozenset({TORQUE, PRESSURE, SPEED})
Plan = tuple[tuple[str, Any, str | None], ...]
"""(rule, judge, the channel a flat-line rule watches or None)"""


def _plan(channel: str | None) -> Plan:
    return tuple((rule, judge, FLATLINE.get(rule)) for rule, judge in JUDGES.items()
                 if channel is None or channel in DEPENDS.get(rule, (channel,)))


PLAN_ALL = _plan(None)
PLAN_CLOCK = tuple(step for step in PLAN_ALL if step[0] not in DEPENDS)
PLANS: dict[str, Plan] = {c: _plan(c) for c in (TORQUE, PRESSURE, SPEED, PLUG,
                                                "motor_torque_pct", "motor_current_a")}
