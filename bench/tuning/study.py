"""The tuning study: detection delay against false alarms as on-delay and deadband vary, for the
model rules and torque-high, under the service's own evaluator (:mod:`bench.tuning.runs`).

Each setting (on-delay, deadband) is set on the four rules at once through the feeder's
``bands`` (``rule_configs``), and every seed runs its full day and faults again under it: the
band's learning depends on when alarms fire, so nothing is replayed or re-implemented here.

- **False alarms**: activations of the rule over the healthy day (an alarm raised before a
  fault's onset is one of these, never a negative delay), per simulated day.
- **Detection delay**: the rule's first activation at or after the fault's onset minus the
  onset; missed if it never activates within the fault's run.
- **Glitches**: ``sensor_faults`` (stuck values, 5 × torque spikes on 2 % of samples, NaN,
  dropouts; 10 Hz, calibrated on its first 2 minutes) through the same evaluator per on-delay:
  it has no process fault, so any activation of these rules is a false alarm.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from adapters.simulator import SCENARIOS, PlantConfig, simulate
from bench.tuning.runs import DAY_S, T0, SeedRun, context, false_alarms, run_seed
from core.clock import to_us
from service.alarms.evaluator import Evaluator
from service.alarms.rules import DEFAULT_RULES


@dataclass(frozen=True)
class RuleCase:
    """A rule and the fault that should raise it."""

    rule: str
    fault: str


CASES = (
    RuleCase("seizure_torque_above_model", "densification_seizure"),
    RuleCase("seizure_torque_high", "densification_seizure"),
    RuleCase("blowback_torque_below_model", "starved_feed"),
    RuleCase("blowback_plug_loose", "starved_feed"),
)
RULES = tuple(c.rule for c in CASES)
FAULTS = tuple(dict.fromkeys(c.fault for c in CASES))
FA_TARGET_PER_DAY = 0.25
"""A recommended setting raises at most this many false alarms per feeder-day, per rule [1/d]"""
MIN_ON_DELAY_S = 1.0
"""Shortest on-delay recommended: at 0 one sample raises an alarm [s]"""


@dataclass(frozen=True)
class Config:
    quick: bool
    seeds: int
    day_s: float
    on_delays_s: tuple[float, ...]
    deadbands: tuple[float, ...]
    glitch_seeds: int
    jobs: int

    @property
    def settings(self) -> list[tuple[float, float]]:
        return [(on, db) for db in self.deadbands for on in self.on_delays_s]


def overrides(on_delay_s: float, deadband: float) -> dict[str, dict[str, float]]:
    return {rule: {"on_delay_s": on_delay_s, "deadband": deadband} for rule in RULES}


@dataclass
class SettingRun:
    """One seed under one setting: per rule its false alarms and detection delay."""

    on_delay_s: float
    deadband: float
    seed: int
    false_alarms: dict[str, int] = field(default_factory=dict)
    delay_s: dict[str, float] = field(default_factory=dict)
    """NaN: missed"""


def score(run: SeedRun, on_delay_s: float, deadband: float) -> SettingRun:
    out = SettingRun(on_delay_s, deadband, run.seed)
    faults = {f.fault: f for f in run.faults}
    for case in CASES:
        out.false_alarms[case.rule] = false_alarms(run.healthy, [case.rule])
        fault = faults[case.fault]
        first = fault.first([case.rule])
        out.delay_s[case.rule] = (math.nan if first is None
                                  else (first - fault.onset_us) / 1e6)
    return out


def setting_task(task: tuple[float, float, int, float]) -> SettingRun:
    on_delay_s, deadband, seed, day_s = task
    run = run_seed(seed, overrides(on_delay_s, deadband), FAULTS, day_s)
    return score(run, on_delay_s, deadband)


def glitch_task(task: tuple[float, int]) -> tuple[float, set[str]]:
    """The rules ``sensor_faults`` raises at this on-delay (NaN dropped, as the adapter base
    does; the feeder calibrates itself on the scenario's healthy opening)."""
    on_delay_s, seed = task
    scenario = SCENARIOS["sensor_faults"]
    config = PlantConfig(seed=seed, channels=("screw_torque_nm", "reactor_pressure_pa",
                                              "screw_speed_rad_s"))
    ctx = context({rule: {"on_delay_s": on_delay_s} for rule in RULES}, scenario.healthy_s)
    evaluator, raised = Evaluator(), set()
    for r in simulate(config, scenario, scenario.duration_s, T0):
        if not math.isfinite(r.value):
            continue
        ts = to_us(r.time)
        for o in evaluator.step(ctx, r.channel, ts, r.value, ts):
            if o.kind == "condition" and o.active and o.rule in RULES:
                raised.add(o.rule)
    return on_delay_s, raised


@dataclass(frozen=True)
class Row:
    rule: str
    fault: str
    on_delay_s: float
    deadband: float
    seeds: int
    median_delay_s: float
    p25: float
    p75: float
    missed_fraction: float
    false_alarms: int
    days: float

    @property
    def false_alarms_per_day(self) -> float:
        return self.false_alarms / self.days

    @property
    def fa_upper_per_day(self) -> float:
        """One-sided 95 % upper bound on the rate (3 / days when none was seen) [1/d]"""
        return poisson_upper(self.false_alarms) / self.days


def poisson_upper(n: int, conf: float = 0.95) -> float:
    """Upper confidence limit of a Poisson mean after ``n`` events (bisection on the CDF)."""
    lo, hi = float(n), float(n) + 10.0 + 10.0 * math.sqrt(n + 1)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        term = cdf = math.exp(-mid)
        for i in range(1, n + 1):
            term *= mid / i
            cdf += term
        lo, hi = (mid, hi) if cdf > 1.0 - conf else (lo, mid)
    return 0.5 * (lo + hi)


def aggregate(runs: Sequence[SettingRun], cfg: Config) -> list[Row]:
    rows = []
    for case in CASES:
        for on_delay_s, deadband in cfg.settings:
            mine = [r for r in runs if (r.on_delay_s, r.deadband) == (on_delay_s, deadband)]
            delays = [r.delay_s[case.rule] for r in mine]
            hit = [d for d in delays if not math.isnan(d)]
            q = np.percentile(hit, [25, 50, 75]).tolist() if hit else [math.nan] * 3
            rows.append(Row(case.rule, case.fault, on_delay_s, deadband, len(mine), q[1], q[0],
                            q[2], 1.0 - len(hit) / max(len(delays), 1),
                            sum(r.false_alarms[case.rule] for r in mine),
                            len(mine) * cfg.day_s / DAY_S))
    return rows


@dataclass(frozen=True)
class Study:
    """Everything one run of the study found."""

    cfg: Config
    rows: list[Row]
    glitches: dict[tuple[str, float], int]
    """(rule, on-delay) → ``sensor_faults`` seeds in which the rule went active"""
    seconds: float = 0.0

    def row(self, rule: str, on: float, db: float) -> Row | None:
        for r in self.rows:
            if (r.rule, r.on_delay_s, r.deadband) == (rule, on, db):
                return r
        return None

    def recommend(self, rule: str, floor_s: float = MIN_ON_DELAY_S) -> Row | None:
        """The fastest setting (median delay; ties: fewer false alarms, the default deadband,
        the shorter on-delay) with an on-delay of at least ``floor_s`` that misses nothing,
        stays at or below :data:`FA_TARGET_PER_DAY` and raises nothing on the glitches."""
        default_db = DEFAULT_RULES[rule].deadband
        ok = [r for r in self.rows if r.rule == rule and r.on_delay_s >= floor_s
              and r.missed_fraction == 0 and r.false_alarms_per_day <= FA_TARGET_PER_DAY
              and self.glitches.get((rule, r.on_delay_s), 0) == 0]
        if not ok:
            return None
        return min(ok, key=lambda r: (r.median_delay_s, r.false_alarms_per_day,
                                      abs(r.deadband - default_db), r.on_delay_s))


def run_all(cfg: Config) -> Study:
    """Every (setting, seed) and the glitch runs, over ``cfg.jobs`` processes."""
    tasks = [(on, db, seed, cfg.day_s) for on, db in cfg.settings for seed in range(cfg.seeds)]
    glitch_tasks = [(on, seed) for on in cfg.on_delays_s for seed in range(cfg.glitch_seeds)]
    if cfg.jobs <= 1:
        runs = [setting_task(t) for t in tasks]
        glitched = [glitch_task(t) for t in glitch_tasks]
    else:
        with ProcessPoolExecutor(max_workers=cfg.jobs) as pool:
            runs = list(pool.map(setting_task, tasks))
            glitched = list(pool.map(glitch_task, glitch_tasks))
    glitches = {(rule, on): 0 for rule in RULES for on in cfg.on_delays_s}
    for on, raised in glitched:
        for rule in raised:
            glitches[(rule, on)] += 1
    return Study(cfg, aggregate(runs, cfg), glitches)

