"""The alarm rules as data: one :class:`Rule` record per rule, and every table derived from them.

A rule is its configuration (:class:`RuleConfig`, named fields, overridable per feeder in the
feeder's ``bands``), its judge (a pure function of the evaluator's state at one instant, the
feeder's context and the rule's configuration, returning a :class:`Judgement`), the channels
whose readings can change its verdict, whether it uses the model, the clock it is judged by and
its category. :class:`RuleSet` derives the tables the evaluator walks (defaults, dependencies,
judges, model rules, the data-quality rules that suppress them, the wall-clock rules, the plan
per channel) from that one list, :data:`RULES`.

**Per-reading semantics** (what a vectorised evaluation must reproduce). Each reading, in the
order of its batch sorted by time (stable), first updates its channel's latest value, then
judges exactly the rules of :attr:`RuleSet.plans` for its channel at the event clock (the
newest reading time seen): the rule's judge reads the latest value of every channel, and its
verdict goes through :func:`service.alarms.debounce.debounce`. A reading older than the last
one of its channel is *late*: stored, never judged. Only staleness is judged by the wall clock.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any, NamedTuple

from service.alarms.band import Limits

if TYPE_CHECKING:
    from service.alarms.evaluator import Evaluator

log = logging.getLogger("plugwatch.alarms")

TORQUE = "screw_torque_nm"
PRESSURE = "reactor_pressure_pa"
SPEED = "screw_speed_rad_s"
PLUG = "plug_pressure_pa"
CHANNELS = (TORQUE, PRESSURE, SPEED, PLUG, "motor_torque_pct", "motor_current_a")
"""Channels a plan exists for (every channel the service stores)"""

CATEGORIES = ("process", "data_quality", "system")
"""process: the feeder; data_quality: its instruments; system: PlugWatch itself"""
PRIORITIES = ("critical", "high", "medium", "low")
CLOCKS = ("event", "wall")

PLUG_MIN_RATIO = 1.2
"""Torque-inferred plug pressure must exceed this × reactor pressure to seal [-]"""
LOOSE_BELOW_BAND = 0.75
"""The plug-loose threshold never lies above this × the band's bottom [-]"""
RUNNING_FRACTION = 0.1
"""The screw counts as running above this fraction of its rated speed [-]"""
DIVE_WINDOW_S = 5.0
"""Window for the blown-plug torque dive and reactor-pressure fall [s]"""
PRESSURE_FALL = 0.1
"""Fractional reactor-pressure fall that, with a torque dive, means a blown plug [-]"""


@dataclass(frozen=True, slots=True)
class RuleConfig:
    """How one rule alarms: the fields a feeder's ``bands["rules"][rule]`` may override."""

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
    """The rule's main parameter; its meaning and unit are the rule's ``limit_means``"""


OVERRIDABLE = tuple(f.name for f in fields(RuleConfig))
"""Fields of a rule a feeder may override"""


@dataclass(frozen=True, slots=True)
class FeederContext:
    """What the rules need to know about a feeder besides its readings, for one stretch of event
    time (its feedstock then)."""

    rated_torque_nm: float
    """Motor rated torque × gear ratio × efficiency [N·m]"""
    rated_speed_rad_s: float
    """Rated screw speed [rad/s]"""
    max_plug_pressure_pa: float | None
    """Plug pressure limit [Pa]"""
    torque_per_pa: float | None
    """Model torque per pascal of reactor pressure for the feedstock of this stretch [N·m/Pa]"""
    peak_ratio: float | None
    """Model peak plug pressure per pascal of reactor pressure [-]"""
    rules: dict[str, RuleConfig]
    """Every rule's configuration for this feeder (:func:`rule_configs`)"""
    feedstock_since_us: int | None = None
    """When the feedstock of this stretch was loaded [µs]"""
    auto_calibrate_s: float | None = None
    """Calibrate from the first healthy seconds when there is no calibration [s]"""
    ruleset: RuleSet | None = None
    """The rules evaluated (None: :data:`RULESET`)"""


@dataclass(frozen=True, slots=True)
class Outcome:
    """A rule's debounced condition changed, or its suppression did, at ``at_us`` [µs] of the
    clock that caused it."""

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


UNJUDGED = Judgement(None, None)
Judge = Callable[["Evaluator", FeederContext, RuleConfig], Judgement]


@dataclass(frozen=True, slots=True)
class Rule:
    """One alarm rule, as data."""

    name: str
    title: str
    config: RuleConfig
    """Its default configuration"""
    limit_means: str
    """What ``config.limit`` is, with its unit in brackets"""
    category: str
    """process, data_quality or system (:data:`CATEGORIES`)"""
    hazard: str | None
    """seizure or blowback for a process rule"""
    judge: Judge | None
    """None: judged outside the plan (staleness by the wall clock, the engine's health)"""
    depends: tuple[str, ...] | None
    """Channels whose readings can change its verdict; None: every reading (it reads the event
    clock)"""
    uses_model: bool = False
    """Judged against the calibrated model: suppressed while a model input's data is bad"""
    clock: str = "event"
    """event (the readings' time) or wall (the server's clock)"""
    watches: str | None = None
    """The channel a data-quality rule watches"""
    limit_range: tuple[float, float] = (0.0, math.inf)
    """Values a feeder may set ``limit`` to (inclusive), in its unit"""


class Step(NamedTuple):
    """One rule of a plan: its name, judge and the channel it watches (flat-line rules)."""

    rule: str
    judge: Judge
    watches: str | None


class RuleSet:
    """Every table the evaluator and the service need, derived from one list of rules."""

    def __init__(self, rules: Sequence[Rule]) -> None:
        self.rules: dict[str, Rule] = {r.name: r for r in rules}
        self.defaults: dict[str, RuleConfig] = {r.name: r.config for r in rules}
        self.depends: dict[str, tuple[str, ...]] = {
            r.name: r.depends for r in rules if r.depends is not None}
        self.judges: dict[str, Judge] = {r.name: r.judge for r in rules if r.judge is not None}
        self.model_rules: tuple[str, ...] = tuple(r.name for r in rules if r.uses_model)
        self.process_rules: frozenset[str] = frozenset(
            r.name for r in rules if r.category == "process")
        self.suppressors: tuple[str, ...] = tuple(
            r.name for r in rules if r.category == "data_quality" and r.watches is not None)
        """Data-quality rules whose activity suppresses the model rules"""
        self.wall_rules: tuple[Rule, ...] = tuple(
            r for r in rules if r.clock == "wall" and r.watches is not None)
        """Staleness: judged by the wall clock, per watched channel"""
        self.stale_of: dict[str, str] = {r.watches: r.name for r in self.wall_rules
                                         if r.watches is not None}
        self.plan_all: tuple[Step, ...] = self._plan(None)
        self.plan_clock: tuple[Step, ...] = tuple(
            s for s in self.plan_all if s.rule not in self.depends)
        self.plans: dict[str, tuple[Step, ...]] = {c: self._plan(c) for c in CHANNELS}

    def _plan(self, channel: str | None) -> tuple[Step, ...]:
        return tuple(Step(r.name, r.judge, r.watches if r.clock == "event" else None)
                     for r in self.rules.values() if r.judge is not None and r.clock == "event"
                     and (channel is None or r.depends is None or channel in r.depends))

    def configs(self, bands: Mapping[str, Any] | None) -> dict[str, RuleConfig]:
        """Defaults merged with a feeder's ``bands["rules"]`` overrides, field by field. The API
        checks them; a value stored before it did that the rules cannot use (a string for a
        number, an unknown rule or field) is ignored with a warning, never judged."""
        merged = dict(self.defaults)
        rules = (bands or {}).get("rules") if isinstance(bands, Mapping) else None
        for name, changes in (rules.items() if isinstance(rules, Mapping) else ()):
            if name not in merged or not isinstance(changes, Mapping):
                log.warning("bands.rules.%s: ignored (not a rule's overrides)", name)
                continue
            usable = {k: v for k, v in changes.items() if _usable(k, v)}
            for field_name in set(changes) - set(usable):
                log.warning("bands.rules.%s.%s: stored value %r ignored", name, field_name,
                            changes[field_name])
            merged[name] = replace(merged[name], **usable)
        return merged


def _usable(field_name: str, value: Any) -> bool:
    if field_name == "priority":
        return value in PRIORITIES
    return (field_name in OVERRIDABLE and isinstance(value, int | float)
            and not isinstance(value, bool) and math.isfinite(value))


# ---------------------------------------------------------------------------- the snapshot


class Snapshot(NamedTuple):
    """The values every model rule reads, at one instant of the event clock (a tuple: one is
    made per reading of a model input)."""

    torque_nm: float | None
    pressure_pa: float | None
    expected_nm: float | None
    """k × model torque per Pa × reactor pressure [N·m], None without a calibration"""
    peak_pa: float | None
    """Model peak plug pressure at this reactor pressure [Pa]"""
    inferred_pa: float | None
    """Torque-inferred plug pressure: model peak × measured / expected torque [Pa]"""
    running: bool
    band: Limits | None
    """The band in force, relative to k (None without a calibration)"""

    @classmethod
    def of(cls, s: Evaluator, ctx: FeederContext) -> Snapshot:
        t, p, w = s.last.get(TORQUE), s.last.get(PRESSURE), s.last.get(SPEED)
        torque, pressure = (t[1] if t else None), (p[1] if p else None)
        expected = peak = inferred = None
        calibration = s.calibration
        band = s.limits(ctx) if calibration is not None else None
        if pressure is not None:
            if ctx.peak_ratio is not None:
                peak = ctx.peak_ratio * max(pressure, 0.0)
            if calibration is not None and ctx.torque_per_pa is not None and pressure > 0:
                expected = calibration.k * ctx.torque_per_pa * pressure
        if expected is not None and peak is not None and torque is not None and expected > 0:
            inferred = peak * torque / expected
        running = w is None or abs(w[1]) > RUNNING_FRACTION * ctx.rated_speed_rad_s
        return cls(torque, pressure, expected, peak, inferred, running, band)


def snapshot(s: Evaluator, ctx: FeederContext) -> Snapshot:
    """The snapshot of the current evaluation (made once per reading, read by every rule)."""
    return s.snap if s.snap is not None else Snapshot.of(s, ctx)


# ------------------------------------------------------------------------------ the judges


def _above(value: float | None, limit: float | None, deadband: float, what: str,
           unit: str) -> Judgement:
    if value is None or limit is None or not math.isfinite(limit):
        return UNJUDGED
    return Judgement(value > limit, value < limit * (1.0 - deadband), value, limit, what, unit)


def _below(value: float | None, limit: float | None, deadband: float, what: str,
           unit: str) -> Judgement:
    if value is None or limit is None or not math.isfinite(limit):
        return UNJUDGED
    return Judgement(value < limit, value > limit * (1.0 + deadband), value, limit, what, unit)


def torque_high(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
    return _above(snapshot(s, ctx).torque_nm, config.limit * ctx.rated_torque_nm,
                  config.deadband, "screw torque", "N·m")


def plug_pressure(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
    if ctx.max_plug_pressure_pa is None:
        return UNJUDGED
    snap = snapshot(s, ctx)
    candidates = [v for v in (snap.peak_pa, snap.inferred_pa) if v is not None]
    value = max(candidates) if candidates else None
    return _above(value, config.limit * ctx.max_plug_pressure_pa, config.deadband,
                  "peak plug pressure", "Pa")


def torque_above_model(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
    snap = snapshot(s, ctx)
    if snap.expected_nm is None or snap.band is None:
        return UNJUDGED
    return _above(snap.torque_nm, snap.expected_nm * snap.band.upper, config.deadband,
                  "screw torque", f"N·m (top of the {snap.band.mode} band)")


def torque_below_model(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
    snap = snapshot(s, ctx)
    if snap.expected_nm is None or snap.band is None:
        return UNJUDGED
    if not snap.running:
        return Judgement(False, True)
    return _below(snap.torque_nm, snap.expected_nm * snap.band.lower, config.deadband,
                  "screw torque", f"N·m (bottom of the {snap.band.mode} band)")


def plug_loose_floor(config: RuleConfig, band: Limits, peak_pa: float,
                     pressure_pa: float) -> float:
    """The plug-loose threshold [Pa]: ``limit`` × the predicted peak, lowered to stay a quarter
    below the band's bottom where the feeder's healthy band reaches low, and never below what
    seals against the reactor."""
    fraction = min(config.limit, LOOSE_BELOW_BAND * band.lower)
    return max(fraction * peak_pa, PLUG_MIN_RATIO * pressure_pa)


def plug_loose(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
    snap = snapshot(s, ctx)
    inferred, peak, pressure, band = snap.inferred_pa, snap.peak_pa, snap.pressure_pa, snap.band
    if inferred is None or peak is None or pressure is None or band is None:
        return UNJUDGED
    if not snap.running:
        return Judgement(False, True)
    return _below(inferred, plug_loose_floor(config, band, peak, pressure), config.deadband,
                  "torque-inferred plug pressure", "Pa")


def blown_plug(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
    torque, pressure = s.windows.get(TORQUE), s.windows.get(PRESSURE)
    if not torque or not pressure:
        return UNJUDGED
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


def flatline(channel: str) -> Judge:
    def judge(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
        since = s.flat_since.get(channel)
        if since is None:
            return UNJUDGED
        age_s = (s.clock_us - since) / 1e6
        flat = age_s >= config.limit
        return Judgement(flat, not flat, age_s, config.limit, f"{channel} unchanged for", "s")

    return judge


# ------------------------------------------------------------------------------- the rules


def _config(priority: str, on_delay_s: float, off_delay_s: float, deadband: float,
            re_alarm_s: float, limit: float) -> RuleConfig:
    return RuleConfig(priority=priority, on_delay_s=on_delay_s, off_delay_s=off_delay_s,
                      deadband=deadband, re_alarm_s=re_alarm_s, limit=limit)


_RATED = "fraction of the drive's rated screw torque [-]"
_FLOOR = ("floor of the band's half-width: the band never lies inside expected × (1 ± limit) "
          "[-]")
_FLAT = "seconds a channel may read exactly the same value [s]"
_STALE = "seconds without a new reading, by the wall clock [s]"

RULES: tuple[Rule, ...] = (
    Rule("seizure_torque_high", "Screw torque high",
         _config("high", 2.0, 5.0, 0.05, 600.0, 0.80), _RATED, "process", "seizure",
         torque_high, (TORQUE,), limit_range=(0.01, 4.0)),
    Rule("seizure_torque_high_high", "Screw torque high-high",
         _config("critical", 0.5, 5.0, 0.03, 300.0, 0.95), _RATED, "process", "seizure",
         torque_high, (TORQUE,), limit_range=(0.01, 4.0)),
    Rule("seizure_plug_pressure", "Plug pressure above maximum",
         _config("high", 2.0, 5.0, 0.05, 600.0, 1.0),
         "fraction of the feeder's max_plug_pressure_pa [-]", "process", "seizure",
         plug_pressure, (TORQUE, PRESSURE), uses_model=True, limit_range=(0.01, 10.0)),
    Rule("seizure_torque_above_model", "Torque above the feeder's band",
         _config("medium", 10.0, 10.0, 0.02, 1800.0, 0.10), _FLOOR, "process", "seizure",
         torque_above_model, (TORQUE, PRESSURE), uses_model=True, limit_range=(0.0, 0.99)),
    Rule("blowback_plug_loose", "Plug too loose",
         _config("high", 5.0, 5.0, 0.05, 600.0, 0.5),
         "threshold of torque-inferred plug pressure as a fraction of the predicted peak, "
         f"at most {LOOSE_BELOW_BAND:g} × the band's bottom [-]", "process", "blowback",
         plug_loose, (TORQUE, PRESSURE, SPEED), uses_model=True, limit_range=(0.0, 1.0)),
    Rule("blowback_torque_below_model", "Torque below the feeder's band",
         _config("medium", 10.0, 10.0, 0.02, 1800.0, 0.10), _FLOOR, "process", "blowback",
         torque_below_model, (TORQUE, PRESSURE, SPEED), uses_model=True,
         limit_range=(0.0, 0.99)),
    Rule("blowback_blown_plug", "Blown plug",
         _config("critical", 0.0, 30.0, 0.0, 300.0, 0.5),
         f"fraction the torque must dive by within {DIVE_WINDOW_S:g} s while reactor pressure "
         f"falls by {PRESSURE_FALL:.0%} [-]", "process", "blowback", blown_plug,
         (TORQUE, PRESSURE), limit_range=(0.01, 0.99)),
    Rule("dq_flatline_screw_torque_nm", "Screw torque flat-lined",
         _config("low", 0.0, 0.0, 0.0, 0.0, 30.0), _FLAT, "data_quality", None,
         flatline(TORQUE), None, watches=TORQUE, limit_range=(1.0, 86400.0)),
    Rule("dq_flatline_reactor_pressure_pa", "Reactor pressure flat-lined",
         _config("low", 0.0, 0.0, 0.0, 0.0, 30.0), _FLAT, "data_quality", None,
         flatline(PRESSURE), None, watches=PRESSURE, limit_range=(1.0, 86400.0)),
    Rule("dq_stale_screw_torque_nm", "Screw torque stale",
         _config("low", 0.0, 0.0, 0.0, 0.0, 30.0), _STALE, "data_quality", None, None, (),
         clock="wall", watches=TORQUE, limit_range=(1.0, 86400.0)),
    Rule("dq_stale_reactor_pressure_pa", "Reactor pressure stale",
         _config("low", 0.0, 0.0, 0.0, 0.0, 30.0), _STALE, "data_quality", None, None, (),
         clock="wall", watches=PRESSURE, limit_range=(1.0, 86400.0)),
    Rule("dq_alarms_not_evaluated", "Alarms not evaluated",
         _config("high", 0.0, 0.0, 0.0, 0.0, 0.0),
         "unused: active while evaluating the feeder's rules fails [-]", "system", None, None,
         (), clock="wall", limit_range=(0.0, 0.0)),
)
"""Every rule, once. Add a rule here and every table follows."""

RULESET = RuleSet(RULES)
DEFAULT_RULES: dict[str, RuleConfig] = RULESET.defaults
DEPENDS: dict[str, tuple[str, ...]] = RULESET.depends
JUDGES: dict[str, Judge] = RULESET.judges
MODEL_RULES: tuple[str, ...] = RULESET.model_rules
NOT_EVALUATED = "dq_alarms_not_evaluated"
"""The system rule the engine raises when evaluating a feeder's rules fails"""


def rule_configs(bands: Mapping[str, Any] | None) -> dict[str, RuleConfig]:
    """Defaults merged with a feeder's ``bands["rules"]`` overrides (field by field)."""
    return RULESET.configs(bands)


def rule_named(name: str) -> Rule | None:
    return RULESET.rules.get(name)
