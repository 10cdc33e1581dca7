"""Alarm tuning chart: detection delay against false-alarm rate as on-delay and deadband vary.

For the seizure and blowback rules of :mod:`service.alarms.rules`, over many seeded runs of the
simulated plant (:mod:`adapters.simulator`), each (on-delay, deadband) setting is scored by

- **detection delay**: the first moment at or after the fault's first event that the rule's
  alarm is active, minus the moment the fault truly begins — the first sample at which the
  *noise-free* plant state (``plant_state``, no instrument noise, perfect calibration k =
  hidden_k) trips the rule's own raw condition (computed once per scenario, through the rule's
  judge);
- **false-alarm rate**: activations per hour on the ``steady`` scenario (one long run per seed)
  and on the healthy opening of the fault scenarios (before their first event), pooled.

Every run is fed sample by sample to :class:`~service.alarms.rules.Evaluator` (no database),
with a :class:`~service.alarms.rules.FeederContext` built from the model as
``tests/test_simulator.py`` builds it and a calibration (k, spread) fitted the service's way on
the run's healthy opening. The rule's raw verdict (its judge's value against its limit) does not
depend on on-delay or deadband, so each run goes through the Evaluator once, recording every
judgement of the rules of interest, and each setting replays the Evaluator's debounce over
that record; a self-check runs the full Evaluator with ``rule_configs(overrides)`` for some
settings and requires identical activation times.

Writes ``tuning_chart.png``, ``tuning_chart.csv`` and ``tuning_chart.md`` to ``--out``
(default ``docs/benchmarks``)::

    python bench/tuning_chart.py [--quick] [--out DIR] [--seeds N] [--jobs N]
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/tuning_chart.py``
    sys.path.insert(0, str(REPO_ROOT))

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from adapters.simulator import (  # noqa: E402
    SCENARIOS,
    Event,
    PlantConfig,
    Scenario,
    measure,
    plant_state,
    ramp,
    simulate,
)
from core.clock import to_us  # noqa: E402
from model import Scene, evaluate  # noqa: E402
from service.alarms.rules import (  # noqa: E402
    DEFAULT_RULES,
    DEPENDS,
    JUDGES,
    PRESSURE,
    SPEED,
    TORQUE,
    Evaluator,
    FeederContext,
    rule_configs,
)

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Mask = npt.NDArray[np.bool_]

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
PNG_NAME = "tuning_chart.png"
CSV_NAME = "tuning_chart.csv"
MD_NAME = "tuning_chart.md"

CHANNELS = (TORQUE, PRESSURE, SPEED)
"""What the rules read, in the order of one sample (the simulator's order)"""
T0 = dt.datetime(2024, 1, 1, tzinfo=dt.UTC)
T0_US = to_us(T0)
BUCKET_S = 10.0
"""Calibration bucket, the service's default [s]"""
WANDER_STEP_S = 2.0
"""Knot spacing of the feed-variability path (linear ramps between knots) [s]"""
WANDER_STREAM = 3000
"""RNG stream of the feed variability (the simulator uses 0-2 and 1000 + event index)"""
FA_TARGET_PER_H = 0.1
"""False-alarm rate a recommended setting must stay at or below on every noise variant [1/h]"""
MIN_ON_DELAY_S = 1.0
"""Shortest on-delay recommended: at 0 one sample raises an alarm, and the simulated glitches
are one-sided (spikes up), so the data cannot vouch for 0 s on a rule that trips below [s]"""


@dataclass(frozen=True)
class RuleCase:
    """One rule, the fault scenario that should raise it, and which way it trips."""

    rule: str
    scenario: str
    above: bool
    """The rule trips above its limit (else below): how the deadband applies"""


CASES = (
    RuleCase("seizure_torque_above_model", "densification_seizure", True),
    RuleCase("seizure_torque_high", "densification_seizure", True),
    RuleCase("blowback_torque_below_model", "starved_feed", False),
    RuleCase("blowback_plug_loose", "starved_feed", False),
)
RULES = tuple(c.rule for c in CASES)
FAULT_SCENARIOS = tuple(dict.fromkeys(c.scenario for c in CASES))


@dataclass(frozen=True)
class Noise:
    """How noisy the plant is: white instrument noise on torque, plus optional feed variability
    (true torque × exp of an Ornstein-Uhlenbeck process), which the reactor pressure does not
    explain and the calibrated band therefore sees."""

    name: str
    label: str
    torque_noise_rel: float
    wander_rel: float = 0.0
    """Std of the log torque multiplier [-]"""
    wander_tau_s: float = 0.0
    """Its correlation time [s]"""


NOISES = (
    Noise("default", "simulator defaults (1 % white torque noise)", 0.01),
    Noise("noisy", "3 % white torque noise", 0.03),
    Noise("wander", "1 % white + feed variability (σ 5 %, τ 20 s)", 0.01, 0.05, 20.0),
)


@dataclass(frozen=True)
class Config:
    quick: bool
    seeds: int
    steady_s: float
    on_delays_s: tuple[float, ...]
    deadbands: tuple[float, ...]
    checks: tuple[tuple[float, float], ...]
    """(on-delay, deadband) settings the self-check runs through the full Evaluator"""
    check_steady_s: float
    """Length of the steady run the self-check uses [s]"""
    glitch_seeds: int
    """Seeds of ``sensor_faults`` run per on-delay"""
    jobs: int
    out_dir: Path

    @property
    def settings(self) -> list[tuple[float, float]]:
        return [(on, db) for db in self.deadbands for on in self.on_delays_s]


# -------------------------------------------------------------------------------- the plant


def plant_config(noise: Noise, seed: int) -> PlantConfig:
    return PlantConfig(seed=seed, torque_noise_rel=noise.torque_noise_rel, channels=CHANNELS)


def steady_scenario(steady_s: float) -> Scenario:
    base = SCENARIOS["steady"]
    return Scenario(base.name, base.doc, base.events, steady_s, base.healthy_s, base.alarms)


def wander_events(noise: Noise, seed: int, scenario: Scenario, duration_s: float,
                  ) -> tuple[Event, ...]:
    """Feed variability as linear ramps between knots of an exact OU path, on whichever torque
    multiplier (densification or starvation) the scenario itself leaves alone."""
    if noise.wander_rel <= 0:
        return ()
    used = {e.kind for e in scenario.events}
    level = "densification" if "densification" not in used else "starvation"
    if level in used:
        raise ValueError(f"{scenario.name} moves both torque multipliers; no room for wander")
    n = math.ceil(duration_s / WANDER_STEP_S) + 1
    rng = np.random.default_rng((seed, WANDER_STREAM))
    phi = math.exp(-WANDER_STEP_S / noise.wander_tau_s)
    shocks = rng.standard_normal(n) * noise.wander_rel * math.sqrt(1.0 - phi * phi)
    x = np.empty(n)
    x[0] = rng.standard_normal() * noise.wander_rel
    for i in range(1, n):
        x[i] = phi * x[i - 1] + shocks[i]
    w = np.exp(x).tolist()
    return (ramp(0.0, level, w[0]),
            *(ramp(i * WANDER_STEP_S, level, w[i + 1], over_s=WANDER_STEP_S)
              for i in range(n - 1)))


def plan(noise: Noise, seed: int, scenario: Scenario, duration_s: float) -> Scenario:
    extra = wander_events(noise, seed, scenario, duration_s)
    if not extra:
        return scenario
    return scenario + Scenario("feed_variability", "feed variability", extra, duration_s,
                               scenario.healthy_s)


@dataclass(frozen=True)
class Run:
    """One simulated run as the rules receive it: sample times and each channel's values."""

    t_us: list[int]
    values: dict[str, list[float]]


def readings(noise: Noise, seed: int, scenario: Scenario, duration_s: float) -> Run:
    """The plant's measured channels, exactly as ``simulate`` reports them (no faults here)."""
    config = plant_config(noise, seed)
    state = plant_state(config, plan(noise, seed, scenario, duration_s), duration_s)
    measured = measure(config, state)
    t_us = [T0_US + round(s * 1e6) for s in state.t_s.tolist()]
    return Run(t_us, {c: measured[c].tolist() for c in CHANNELS})


def noise_free(scenario: Scenario, duration_s: float) -> Run:
    """The true plant state (no wander, no instrument noise, no quantisation)."""
    state = plant_state(PlantConfig(channels=CHANNELS), scenario, duration_s)
    t_us = [T0_US + round(s * 1e6) for s in state.t_s.tolist()]
    return Run(t_us, {TORQUE: state.torque_nm.tolist(),
                      PRESSURE: state.reactor_pressure_pa.tolist(),
                      SPEED: state.speed_rad_s.tolist()})


# ------------------------------------------------------------------------------ the service


@dataclass(frozen=True)
class Unit:
    torque_per_pa: float
    peak_ratio: float


def model_unit() -> Unit:
    config = PlantConfig()
    per_unit = evaluate(Scene(config.geometry, config.feedstock,
                              config.reactor_pressure_pa)).per_unit
    return Unit(per_unit.torque_nm_per_pa.total_nm, per_unit.peak_pressure_ratio)


def context(unit: Unit, k: float, spread: float,
            overrides: Mapping[str, Any] | None = None) -> FeederContext:
    config = PlantConfig()
    return FeederContext(rated_torque_nm=config.rated_screw_torque_nm,
                         rated_speed_rad_s=config.rated_speed_rad_s, max_plug_pressure_pa=None,
                         torque_per_pa=unit.torque_per_pa, peak_ratio=unit.peak_ratio, k=k,
                         spread=spread, rules=rule_configs(overrides))


def calibrate(run: Run, until_s: float, unit: Unit) -> tuple[float, float]:
    """service.alarms.calibration's method: median over 10 s buckets of mean torque / (model
    torque per Pa × mean reactor pressure), spread 1.4826 × MAD / k."""
    t_s = (np.asarray(run.t_us) - T0_US) / 1e6
    keep = t_s < until_s
    bucket = (t_s[keep] // BUCKET_S).astype(np.int64)
    counts = np.bincount(bucket)
    torque = np.bincount(bucket, np.asarray(run.values[TORQUE])[keep]) / counts
    pressure = np.bincount(bucket, np.asarray(run.values[PRESSURE])[keep]) / counts
    ratios = (torque / (unit.torque_per_pa * pressure)).tolist()
    k = statistics.median(ratios)
    return k, 1.4826 * statistics.median(abs(r - k) for r in ratios) / k


@dataclass
class Trace:
    """Every judgement of one rule in one run, in the order the Evaluator made them."""

    clock_us: Array
    """Event clock at each judgement [µs]"""
    verdict: npt.NDArray[np.int8]
    """0: cannot judge; 1: value against limit; 2: forced clear (screw stopped)"""
    tripped: Mask
    value: Array
    limit: Array


def record(ctx: FeederContext, run: Run, rules: Sequence[str] = RULES) -> dict[str, Trace]:
    """Feed the run to an Evaluator and record each rule's judgement wherever the Evaluator
    judges it (on readings of the channels it depends on)."""
    evaluator = Evaluator()
    watch = {c: [(r, JUDGES[r]) for r in rules if c in DEPENDS[r]] for c in CHANNELS}
    logs: dict[str, tuple[list[int], list[int], list[bool], list[float], list[float]]] = {
        r: ([], [], [], [], []) for r in rules}
    columns = [(c, run.values[c], watch[c]) for c in CHANNELS]
    for i, ts_us in enumerate(run.t_us):
        for channel, column, judges in columns:
            outcomes = evaluator.step(ctx, channel, ts_us, column[i], ts_us)
            if any(o.kind == "suppression" for o in outcomes):
                raise RuntimeError(f"model rules suppressed at {ts_us}: the replay assumes not")
            for rule, judge in judges:
                j = judge(evaluator, ctx)
                clock, verdict, tripped, value, limit = logs[rule]
                clock.append(evaluator.clock_us)
                if j.tripped is None:
                    verdict.append(0)
                elif j.value is None:
                    verdict.append(2)
                else:
                    verdict.append(1)
                tripped.append(bool(j.tripped))
                value.append(math.nan if j.value is None else j.value)
                limit.append(math.nan if j.limit is None else j.limit)
    return {r: Trace(np.asarray(c, dtype=np.float64), np.asarray(v, dtype=np.int8),
                     np.asarray(t, dtype=bool), np.asarray(x), np.asarray(lim))
            for r, (c, v, t, x, lim) in logs.items()}


def full_evaluator(ctx: FeederContext, run: Run) -> dict[str, list[int]]:
    """Activation times of every rule from the real Evaluator (the self-check's reference)."""
    evaluator = Evaluator()
    first: dict[str, list[int]] = {r: [] for r in RULES}
    for i, ts_us in enumerate(run.t_us):
        for channel in CHANNELS:
            for o in evaluator.step(ctx, channel, ts_us, run.values[channel][i], ts_us):
                if o.kind == "condition" and o.active and o.rule in first:
                    first[o.rule].append(o.at_us)
    return first


# ---------------------------------------------------------------------------- the debounce


def _runs(mask: Mask) -> tuple[IntArray, IntArray]:
    """Start and (inclusive) end indices of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1


class _Phase:
    """Where a disagreement held continuously for ``delay_s`` flips the alarm: the first
    judgement of a run of disagreements at least ``delay_s`` after the run's first one."""

    def __init__(self, disagree: Mask, clock_us: Array, delay_s: float) -> None:
        self.clock_us, self.delay_us = clock_us, delay_s * 1e6
        self.starts, self.ends = _runs(disagree)
        self.fire = np.searchsorted(clock_us, clock_us[self.starts] + self.delay_us)
        self.valid = np.flatnonzero(self.fire <= self.ends)

    def next_flip(self, p: int) -> int | None:
        """The first flip at or after judgement ``p``, the pending timer empty at ``p``."""
        r0 = int(np.searchsorted(self.ends, p))
        if r0 == len(self.ends):
            return None
        start = max(int(self.starts[r0]), p)
        fire = (int(self.fire[r0]) if start == self.starts[r0] else
                int(np.searchsorted(self.clock_us, self.clock_us[start] + self.delay_us)))
        if fire <= self.ends[r0]:
            return fire
        k = int(np.searchsorted(self.valid, r0 + 1))
        return int(self.fire[self.valid[k]]) if k < len(self.valid) else None


def replay(trace: Trace, above: bool, on_delay_s: float, off_delay_s: float,
           deadband: float) -> tuple[Array, Array]:
    """Activation and deactivation times [µs] the Evaluator's debounce gives for the trace.

    Inactive: a tripped judgement disagrees; active: a cleared one does (cleared = back past
    the limit by the deadband, or the screw stopped); a judgement that cannot judge, or agrees,
    empties the pending timer (``Evaluator._debounce``).
    """
    judged = trace.verdict == 1
    with np.errstate(invalid="ignore"):
        back = (trace.value < trace.limit * (1.0 - deadband) if above
                else trace.value > trace.limit * (1.0 + deadband))
    on = _Phase(judged & trace.tripped, trace.clock_us, on_delay_s)
    off = _Phase((trace.verdict == 2) | (judged & back), trace.clock_us, off_delay_s)
    ups: list[int] = []
    downs: list[int] = []
    p = 0
    while (up := on.next_flip(p)) is not None:
        ups.append(up)
        down = off.next_flip(up + 1)
        if down is None:
            break
        downs.append(down)
        p = down + 1
    return trace.clock_us[ups], trace.clock_us[downs]


# ------------------------------------------------------------------------------ the scoring


@dataclass
class SeedResult:
    """One seed of one noise variant: per (rule, on-delay, deadband) the detection delay (NaN:
    missed) and the false alarms over the healthy time."""

    noise: str
    seed: int
    delay_s: dict[tuple[str, float, float], float] = field(default_factory=dict)
    false_alarms: dict[tuple[str, float, float], int] = field(default_factory=dict)
    healthy_s: dict[str, float] = field(default_factory=dict)
    spreads: dict[str, float] = field(default_factory=dict)
    checked: int = 0
    """(setting, rule, run) activation lists the self-check compared with the Evaluator"""
    simulated: int = 0
    """Runs checked against ``simulate()``"""
    seconds: float = 0.0


def fault_start_s(scenario: Scenario) -> float:
    return min(e.at_s for e in scenario.events)


def onsets(unit: Unit) -> dict[str, float]:
    """When each rule's fault truly begins: the first judgement at or after the fault's first
    event at which the noise-free plant, under a perfect calibration, trips the rule."""
    out: dict[str, float] = {}
    for scenario_name in FAULT_SCENARIOS:
        scenario = SCENARIOS[scenario_name]
        # a noise-free reading never changes in steady state: no flat-line judging here
        never = {"limit": math.inf}
        ctx = context(unit, PlantConfig().hidden_k, 0.0, {"rules": {
            "dq_flatline_screw_torque_nm": never, "dq_flatline_reactor_pressure_pa": never}})
        traces = record(ctx, noise_free(scenario, scenario.duration_s),
                        [c.rule for c in CASES if c.scenario == scenario_name])
        start_us = T0_US + fault_start_s(scenario) * 1e6
        for rule, trace in traces.items():
            hit = np.flatnonzero((trace.verdict == 1) & trace.tripped
                                 & (trace.clock_us >= start_us))
            if hit.size == 0:
                raise RuntimeError(f"noise-free {scenario_name} never trips {rule}")
            out[rule] = (trace.clock_us[hit[0]] - T0_US) / 1e6
    return out


def overrides(on_delay_s: float, deadband: float) -> dict[str, Any]:
    return {"rules": {r: {"on_delay_s": on_delay_s, "deadband": deadband} for r in RULES}}


def score(first_alarm: Array, downs: Array, start_us: float, onset_s: float) -> float:
    """Detection delay [s]: the first moment at or after the fault start that the alarm is
    active (an alarm already standing then counts from the start), minus the onset."""
    before = int(np.searchsorted(first_alarm, start_us))
    standing = before > 0 and (len(downs) < before or downs[before - 1] >= start_us)
    if standing:
        return (start_us - T0_US) / 1e6 - onset_s
    if before == len(first_alarm):
        return math.nan
    return float(first_alarm[before] - T0_US) / 1e6 - onset_s


def run_seed(noise: Noise, seed: int, cfg: Config, unit: Unit, onset: Mapping[str, float],
             check: bool) -> SeedResult:
    """Simulate one seed's runs, record them through the Evaluator, score every setting."""
    begun = time.perf_counter()
    result = SeedResult(noise.name, seed)
    recorded: dict[str, tuple[dict[str, Trace], float, float]] = {}
    runs: dict[str, tuple[Run, FeederContext]] = {}
    for name in (*FAULT_SCENARIOS, "steady"):
        scenario = steady_scenario(cfg.steady_s) if name == "steady" else SCENARIOS[name]
        run = readings(noise, seed, scenario, scenario.duration_s)
        k, spread = calibrate(run, scenario.healthy_s, unit)
        ctx = context(unit, k, spread)
        result.spreads[name] = spread
        healthy_end_s = scenario.duration_s if name == "steady" else fault_start_s(scenario)
        recorded[name] = (record(ctx, run), healthy_end_s, scenario.duration_s)
        runs[name] = (run, ctx)
    for case in CASES:
        result.healthy_s[case.rule] = sum(recorded[n][1] for n in ("steady", case.scenario))
        off_delay_s = DEFAULT_RULES[case.rule].off_delay_s
        for on_delay_s, deadband in cfg.settings:
            key = (case.rule, on_delay_s, deadband)
            alarms = 0
            for name in ("steady", case.scenario):
                traces, healthy_end_s, _ = recorded[name]
                ups, downs = replay(traces[case.rule], case.above, on_delay_s, off_delay_s,
                                    deadband)
                end_us = T0_US + healthy_end_s * 1e6
                alarms += int(np.count_nonzero(ups < end_us))
                if name == case.scenario:
                    result.delay_s[key] = score(ups, downs, end_us, onset[case.rule])
            result.false_alarms[key] = alarms
    if check:
        result.checked = self_check(cfg, recorded, runs)
        result.simulated = simulate_check(noise, seed)
    result.seconds = time.perf_counter() - begun
    return result


def self_check(cfg: Config, recorded: Mapping[str, tuple[dict[str, Trace], float, float]],
               runs: Mapping[str, tuple[Run, FeederContext]]) -> int:
    """The replay must give exactly the full Evaluator's activations (shortened steady run)."""
    compared = 0
    for on_delay_s, deadband in cfg.checks:
        for name, (run, ctx) in runs.items():
            n = len(run.t_us)
            if name == "steady":
                n = min(n, round(cfg.check_steady_s * PlantConfig().sample_rate_hz))
            short = Run(run.t_us[:n], {c: v[:n] for c, v in run.values.items()})
            cut_us = short.t_us[-1]
            probe = replace(ctx, rules=rule_configs(overrides(on_delay_s, deadband)))
            truth = full_evaluator(probe, short)
            for case in CASES:
                ups, _ = replay(recorded[name][0][case.rule], case.above, on_delay_s,
                                DEFAULT_RULES[case.rule].off_delay_s, deadband)
                mine = [int(u) for u in ups if u <= cut_us]
                if mine != truth[case.rule]:
                    raise AssertionError(f"replay differs from the Evaluator: {case.rule} on "
                                         f"{name}, on-delay {on_delay_s} s, deadband "
                                         f"{deadband}: {mine[:5]} vs {truth[case.rule][:5]}")
                compared += 1
    return compared


def simulate_check(noise: Noise, seed: int) -> int:
    """The runs here must be exactly what ``simulate`` yields for the same plan."""
    scenario = SCENARIOS[FAULT_SCENARIOS[0]]
    mine = readings(noise, seed, scenario, scenario.duration_s)
    theirs = list(simulate(plant_config(noise, seed), plan(noise, seed, scenario,
                                                           scenario.duration_s),
                           scenario.duration_s, T0))
    flat = [(mine.t_us[i], c, mine.values[c][i]) for i in range(len(mine.t_us)) for c in CHANNELS]
    if flat != [(to_us(r.time), r.channel, r.value) for r in theirs]:
        raise AssertionError(f"readings differ from simulate() for {noise.name} seed {seed}")
    return 1


def glitch_alarms(cfg: Config, unit: Unit, seed: int, on_delay_s: float) -> set[str]:
    """Rules of interest that ``sensor_faults`` (stuck values, 5 × spikes on 2 % of samples,
    NaN, dropouts; default noise) raises through the full Evaluator at this on-delay, every
    deadband at its default: none should, the scenario has no process fault."""
    scenario = SCENARIOS["sensor_faults"]
    config = PlantConfig(seed=seed, channels=CHANNELS)
    finite = [r for r in simulate(config, scenario, scenario.duration_s, T0)
              if math.isfinite(r.value)]  # the adapter base drops NaN
    healthy = [r for r in finite if to_us(r.time) < T0_US + scenario.healthy_s * 1e6]
    opening = Run([to_us(r.time) for r in healthy if r.channel == TORQUE],
                  {c: [r.value for r in healthy if r.channel == c] for c in (TORQUE, PRESSURE)})
    k, spread = calibrate(opening, scenario.healthy_s, unit)
    ctx = context(unit, k, spread, {"rules": {r: {"on_delay_s": on_delay_s} for r in RULES}})
    evaluator, raised = Evaluator(), set()
    for r in finite:
        ts_us = to_us(r.time)
        for o in evaluator.step(ctx, r.channel, ts_us, r.value, ts_us):
            if o.kind == "condition" and o.active and o.rule in RULES:
                raised.add(o.rule)
    return raised


SeedTask = tuple[Noise, int, Config, Unit, dict[str, float], bool]
GlitchTask = tuple[Config, Unit, int, float]


def _task(task: SeedTask | GlitchTask) -> SeedResult | tuple[float, set[str]]:
    if len(task) == 6:
        return run_seed(*task)
    cfg, unit, seed, on_delay_s = task
    return on_delay_s, glitch_alarms(cfg, unit, seed, on_delay_s)


def run_all(cfg: Config) -> tuple[list[SeedResult], dict[str, float], Unit,
                                  dict[tuple[str, float], int]]:
    """Every seed of every noise variant, and the glitch runs (``cfg.jobs`` processes)."""
    unit = model_unit()
    onset = onsets(unit)
    tasks: list[SeedTask | GlitchTask] = [(noise, seed, cfg, unit, onset, seed == 0)
                                          for noise in NOISES for seed in range(cfg.seeds)]
    tasks += [(cfg, unit, seed, on) for on in cfg.on_delays_s for seed in range(cfg.glitch_seeds)]
    if cfg.jobs <= 1:
        done = [_task(t) for t in tasks]
    else:
        with ProcessPoolExecutor(max_workers=cfg.jobs) as pool:
            done = list(pool.map(_task, tasks))
    glitches = {(rule, on): 0 for rule in RULES for on in cfg.on_delays_s}
    results = []
    for item in done:
        if isinstance(item, SeedResult):
            results.append(item)
        else:
            for rule in item[1]:
                glitches[(rule, item[0])] += 1
    return results, onset, unit, glitches


# ------------------------------------------------------------------------------- aggregation


@dataclass(frozen=True)
class Row:
    noise: str
    rule: str
    scenario: str
    on_delay_s: float
    deadband: float
    seeds: int
    median_delay_s: float
    p25: float
    p75: float
    missed_fraction: float
    false_alarms_per_h: float
    false_alarms: int
    healthy_h: float

    @property
    def fa_upper_per_h(self) -> float:
        """One-sided 95 % upper bound on the rate (3 / hours when none was seen) [1/h]"""
        return _poisson_upper(self.false_alarms) / self.healthy_h


def _poisson_upper(n: int, conf: float = 0.95) -> float:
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


def aggregate(results: Sequence[SeedResult], cfg: Config) -> list[Row]:
    rows = []
    for noise in NOISES:
        mine = [r for r in results if r.noise == noise.name]
        for case in CASES:
            healthy_h = sum(r.healthy_s[case.rule] for r in mine) / 3600.0
            for deadband in cfg.deadbands:
                for on_delay_s in cfg.on_delays_s:
                    key = (case.rule, on_delay_s, deadband)
                    delays = [r.delay_s[key] for r in mine]
                    hit = [d for d in delays if not math.isnan(d)]
                    q = (np.percentile(hit, [25, 50, 75]).tolist() if hit
                         else [math.nan] * 3)
                    alarms = sum(r.false_alarms[key] for r in mine)
                    rows.append(Row(noise.name, case.rule, case.scenario, on_delay_s, deadband,
                                    len(mine), q[1], q[0], q[2], 1.0 - len(hit) / len(delays),
                                    alarms / healthy_h, alarms, healthy_h))
    return rows


CSV_FIELDS = ("rule", "scenario", "on_delay_s", "deadband", "seeds", "median_delay_s", "p25",
              "p75", "missed_fraction", "false_alarms_per_h", "noise", "false_alarms",
              "healthy_h", "fa_upper95_per_h")


def write_csv(rows: Sequence[Row], path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_FIELDS)
        for r in rows:
            writer.writerow([r.rule, r.scenario, f"{r.on_delay_s:g}", f"{r.deadband:g}", r.seeds,
                             f"{r.median_delay_s:.2f}", f"{r.p25:.2f}", f"{r.p75:.2f}",
                             f"{r.missed_fraction:.3f}", f"{r.false_alarms_per_h:.4f}",
                             r.noise, r.false_alarms, f"{r.healthy_h:.2f}",
                             f"{r.fa_upper_per_h:.4f}"])


@dataclass(frozen=True)
class Study:
    """Everything one run of the benchmark found."""

    cfg: Config
    unit: Unit
    onset: dict[str, float]
    results: list[SeedResult]
    rows: list[Row]
    glitches: dict[tuple[str, float], int]
    """(rule, on-delay) → ``sensor_faults`` seeds in which the rule went active"""

    def row(self, noise: str, rule: str, on: float, db: float) -> Row | None:
        for r in self.rows:
            if (r.noise, r.rule, r.on_delay_s, r.deadband) == (noise, rule, on, db):
                return r
        return None

    def recommend(self, rule: str, floor_s: float = MIN_ON_DELAY_S) -> Row | None:
        """The setting with the smallest worst-variant median delay among those with an
        on-delay of at least ``floor_s`` that miss nothing, stay at or below the target
        false-alarm rate on every noise variant and raise nothing on the sensor-fault glitches
        (ties: the lower worst false-alarm rate, the deadband nearest the default, the shorter
        on-delay); its row on the variant where it is slowest."""
        by_setting: dict[tuple[float, float], list[Row]] = {}
        for r in self.rows:
            if r.rule == rule:
                by_setting.setdefault((r.on_delay_s, r.deadband), []).append(r)
        default_db = DEFAULT_RULES[rule].deadband
        ok = [(max(r.median_delay_s for r in group), max(r.false_alarms_per_h for r in group),
               abs(db - default_db), on, (on, db)) for (on, db), group in by_setting.items()
              if on >= floor_s and self.glitches.get((rule, on), 0) == 0
              and all(r.missed_fraction == 0 and r.false_alarms_per_h <= FA_TARGET_PER_H
                      for r in group)]
        if not ok:
            return None
        group = by_setting[min(ok)[4]]
        return max(group, key=lambda r: (r.median_delay_s, r.false_alarms_per_h))


# ---------------------------------------------------------------------------------- the chart


def plot(study: Study, path: Path) -> None:
    """Rows: noise variants; columns: rules. Delay (y) against false alarms per hour (x,
    symlog: 0 is on the axis), one line per deadband, one marker shape per on-delay (labelled),
    the shaded band and whiskers the seeds' interquartile range of the delay; rings mark the
    rule's default and the recommended setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    cfg, rows = study.cfg, study.rows
    markers = "os^Dvp*hX<>"
    colours = plt.get_cmap("viridis")
    n_db = len(cfg.deadbands)

    def colour(d: int) -> Any:
        return colours(d / max(n_db - 1, 1) * 0.85)

    def width(d: int) -> float:
        return 1.0 + 2.2 * (n_db - 1 - d) / max(n_db - 1, 1)

    fig, axes = plt.subplots(len(NOISES), len(CASES), figsize=(5.0 * len(CASES),
                                                                 4.0 * len(NOISES) + 1.0),
                             squeeze=False, sharex=True)
    linthresh = 10 ** math.floor(math.log10(min(1.0 / r.healthy_h for r in rows)))
    top = max([r.false_alarms_per_h for r in rows] + [1.0])
    for i, noise in enumerate(NOISES):
        for j, case in enumerate(CASES):
            ax = axes[i][j]
            sel = [r for r in rows if r.noise == noise.name and r.rule == case.rule]
            for d, deadband in enumerate(cfg.deadbands):
                line = sorted((r for r in sel if r.deadband == deadband),
                              key=lambda r: r.on_delay_s)
                xs = [r.false_alarms_per_h for r in line]
                ax.plot(xs, [r.median_delay_s for r in line], "-", color=colour(d), lw=width(d),
                        alpha=0.85, zorder=2 + d)
                ax.fill(xs + xs[::-1], [r.p25 for r in line] + [r.p75 for r in line][::-1],
                        color=colour(d), alpha=0.10, lw=0, zorder=1)
                for m, r in enumerate(line):
                    ax.plot([r.false_alarms_per_h] * 2, [r.p25, r.p75], "-", color=colour(d),
                            lw=0.8, alpha=0.7, zorder=2 + d)
                    ax.plot(r.false_alarms_per_h, r.median_delay_s, markers[m % len(markers)],
                            color=colour(d), ms=7.5 - 3 * d / max(n_db - 1, 1), mec="black",
                            mew=0.4, zorder=3 + d)
                    if d == n_db - 1:
                        ax.annotate(f"{r.on_delay_s:g} s", (r.false_alarms_per_h,
                                                            r.median_delay_s),
                                    xytext=(11, -3), textcoords="offset points", fontsize=7)
                    if r.missed_fraction > 0:
                        ax.annotate(f"{r.missed_fraction:.0%} missed",
                                    (r.false_alarms_per_h, r.median_delay_s), fontsize=7,
                                    xytext=(7, -11), textcoords="offset points", color="red")
            default = DEFAULT_RULES[case.rule]
            best = study.recommend(case.rule)
            for setting, style in (((default.on_delay_s, default.deadband), ("black", 13, "--")),
                                   ((best.on_delay_s, best.deadband) if best else None,
                                    ("red", 17, "-"))):
                ring = study.row(noise.name, case.rule, *setting) if setting else None
                if ring is not None:
                    ax.plot(ring.false_alarms_per_h, ring.median_delay_s, "o", mfc="none",
                            mec=style[0], ms=style[1], mew=1.4, ls="", zorder=20)
            ax.set_xscale("symlog", linthresh=linthresh, linscale=0.6)
            ax.set_xlim(-0.3 * linthresh, top * 2.0)
            ax.grid(True, which="both", alpha=0.3)
            if i == 0:
                ax.set_title(f"{case.rule}\n({case.scenario}; default on-delay "
                             f"{default.on_delay_s:g} s, deadband {default.deadband:g})",
                             fontsize=10)
            if j == 0:
                ax.set_ylabel(f"{noise.name}: {noise.label}\ndetection delay [s]", fontsize=9)
            if i == len(NOISES) - 1:
                ax.set_xlabel("false alarms per hour (symlog; 0 = none seen)")
    handles = [Line2D([], [], color=colour(d), lw=width(d), label=f"deadband {db:g}")
               for d, db in enumerate(cfg.deadbands)]
    handles += [Line2D([], [], ls="", marker=markers[m % len(markers)], color="grey",
                       mec="black", label=f"on-delay {on:g} s")
                for m, on in enumerate(cfg.on_delays_s)]
    handles += [Line2D([], [], ls="", marker="o", mfc="none", mec="black", ms=11, mew=1.4,
                       label="rule default"),
                Line2D([], [], ls="", marker="o", mfc="none", mec="red", ms=13, mew=1.4,
                       label="recommended")]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 13), fontsize=9,
               frameon=False)
    fig.suptitle(f"Alarm tuning: detection delay (median; band and whiskers: interquartile range "
                 f"over {cfg.seeds} seeds) against false alarms per hour (steady + healthy "
                 "openings)", fontsize=12)
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------------------ the report


def _fmt_delay(r: Row) -> str:
    if math.isnan(r.median_delay_s):
        return "missed"
    miss = f", {r.missed_fraction:.0%} missed" if r.missed_fraction else ""
    return f"{r.median_delay_s:.1f} s ({r.p25:.1f}–{r.p75:.1f}){miss}"


def _fmt_fa(r: Row) -> str:
    if r.false_alarms == 0:
        return f"0 (< {r.fa_upper_per_h:.2f})"
    return f"{r.false_alarms_per_h:.2f}"


def machine_lines(cfg: Config, seconds: float) -> list[str]:
    import matplotlib
    import scipy

    run = "python bench/tuning_chart.py" + (" --quick" if cfg.quick else "")
    return [
        f"- Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; run: `{run}` "
        f"({seconds:.0f} s wall, {cfg.jobs} worker process(es))",
        f"- Machine: {platform.platform()}, {platform.machine()}, "
        f"{platform.processor() or 'processor n/a'}, os.cpu_count() = {os.cpu_count()}",
        f"- Python {platform.python_version()}, numpy {np.__version__}, scipy "
        f"{scipy.__version__}, matplotlib {matplotlib.__version__}",
    ]


def headline_lines(study: Study) -> list[str]:
    """Findings computed from the rows (the prose around the numbers is fixed)."""
    cfg, rows = study.cfg, study.rows
    out = []
    for noise in NOISES:
        mine = [r for r in rows if r.noise == noise.name]
        alarmed = sorted({r.on_delay_s for r in mine if r.false_alarms > 0})
        hours = min(r.healthy_h for r in mine)
        if not alarmed:
            out.append(f"- `{noise.name}` ({noise.label}): no false alarm from any rule at any "
                       f"setting in {hours:.0f} healthy hours per rule.")
            continue
        worst = max(mine, key=lambda r: r.false_alarms_per_h)
        clean = [on for on in cfg.on_delays_s if on > max(alarmed)]
        where = (f"on-delay {alarmed[0]:g} s" if len(alarmed) == 1
                 else f"on-delays ≤ {max(alarmed):g} s")
        out.append(f"- `{noise.name}` ({noise.label}): false alarms only at {where} (worst: "
                   f"{worst.rule} at {worst.on_delay_s:g} s / "
                   f"{worst.deadband:g}, {worst.false_alarms_per_h:.2g}/h)"
                   + (f"; none from {clean[0]:g} s on, in {hours:.0f} healthy hours per rule."
                      if clean else "."))
    first, last = cfg.deadbands[0], cfg.deadbands[-1]
    delay_diff = 0.0
    cuts = []
    for r in rows:
        wide = study.row(r.noise, r.rule, r.on_delay_s, last)
        if r.deadband != first or wide is None:
            continue
        if not (math.isnan(r.median_delay_s) or math.isnan(wide.median_delay_s)):
            delay_diff = max(delay_diff, abs(wide.median_delay_s - r.median_delay_s))
        if r.false_alarms > 0:
            cuts.append((1.0 - wide.false_alarms / r.false_alarms, r))
    if cuts:
        cut, at = max(cuts, key=lambda c: c[0])
        out.append(f"- Deadband {first:g} → {last:g}: at most {cut:.0%} fewer false alarms "
                   f"({at.noise}, {at.rule}, on-delay {at.on_delay_s:g} s), and the median delay "
                   f"moves by at most {delay_diff:.1f} s. The on-delay is the knob; the "
                   "deadband only stops re-alarming after a clear.")
    base, loud = NOISES[0].name, NOISES[1].name
    pen = []
    for case in CASES:
        d = DEFAULT_RULES[case.rule]
        a, b = (study.row(n, case.rule, d.on_delay_s, d.deadband) for n in (base, loud))
        if a is not None and b is not None:
            pen.append(f"{case.rule} {a.median_delay_s:.1f} → {b.median_delay_s:.1f} s")
    if pen:
        out.append(f"- An on-delay costs more than itself once noise straddles the limit: the "
                   "condition must hold *without a break* for the whole on-delay, so on a slow "
                   f"ramp the alarm waits until the noise no longer dips back. Default settings, "
                   f"`{base}` → `{loud}`: " + "; ".join(pen) + ".")
    zero_on = cfg.on_delays_s[0]
    glitchy = [rule for rule in RULES if study.glitches.get((rule, zero_on), 0)]
    if glitchy:
        later = any(study.glitches.get((rule, on), 0) for rule in RULES
                    for on in cfg.on_delays_s if on > zero_on)
        out.append(f"- On-delay {zero_on:g} s lets a single-sample glitch through: "
                   + ", ".join(f"`{rule}` went active in {study.glitches[(rule, zero_on)]} of "
                               f"{cfg.glitch_seeds} `sensor_faults` runs" for rule in glitchy)
                   + " (its 5 × torque spikes); "
                   + ("some longer on-delays too (table below)." if later else
                      "no rule did at any longer on-delay."))
    return out


def method_lines(study: Study) -> list[str]:
    cfg, unit, onset, results = study.cfg, study.unit, study.onset, study.results
    checked = sum(r.checked for r in results)
    simulated = sum(r.simulated for r in results)
    spreads = {n.name: statistics.median(s for r in results if r.noise == n.name
                                         for s in r.spreads.values()) for n in NOISES}
    return [
        f"- **Runs.** {cfg.seeds} seeds (0–{cfg.seeds - 1}) × {len(NOISES)} noise variants; per "
        f"seed: `steady` for {cfg.steady_s / 3600:.3g} h and "
        + ", ".join(f"`{n}` ({SCENARIOS[n].duration_s:g} s)" for n in FAULT_SCENARIOS)
        + ", demo plant (`PlantConfig` defaults but the torque noise), channels "
        "screw_torque_nm, reactor_pressure_pa, screw_speed_rad_s at 10 Hz.",
        "- **Noise variants.** " + "; ".join(f"`{n.name}`: {n.label}" for n in NOISES)
        + ". White noise is the simulator's own (`torque_noise_rel`). Feed variability "
        "multiplies the true torque by exp(x), x an Ornstein–Uhlenbeck path sampled every "
        f"{WANDER_STEP_S:g} s and ramped linearly between knots through the simulator's own "
        "`ramp` events (on `densification`, or on `starvation` where the fault drives "
        "densification: both multiply torque only); the reactor pressure does not explain it, "
        "so the calibrated band sees it. It is an illustrative stand-in for feedstock "
        "heterogeneity, not fitted to plant data.",
        "- **Service view.** `FeederContext` from the model as in `tests/test_simulator.py` "
        f"(torque per Pa {unit.torque_per_pa:.4g} N·m/Pa, peak ratio {unit.peak_ratio:.4g}); "
        "k and spread fitted the service's way (10 s buckets, median, 1.4826 × MAD) on each "
        "run's healthy opening (steady: its first 600 s), so the band half-width is max(3 × "
        "spread, 0.15). Median fitted spread: "
        + ", ".join(f"{n} {s:.4f}" for n, s in spreads.items()) + ".",
        "- **Settings.** on-delay ∈ {" + ", ".join(f"{x:g}" for x in cfg.on_delays_s)
        + "} s × deadband ∈ {" + ", ".join(f"{x:g}" for x in cfg.deadbands) + "}, set on all "
        "four rules through `rule_configs({'rules': {rule: {'on_delay_s': …, 'deadband': "
        "…}}})`; every other field (off-delay, limit) at its default: off-delay "
        + ", ".join(f"{c.rule} {DEFAULT_RULES[c.rule].off_delay_s:g} s" for c in CASES) + ".",
        "- **Fault onset (\"truly begins\").** From the noise-free plant state "
        "(`adapters.simulator.plant_state`, which the simulator exposes), not from the event "
        "times: the first judgement at or after the fault's first event (120 s in both "
        "scenarios) at which the true torque, pressure and speed — no noise, no quantisation, "
        "no feed variability — under a perfect calibration (k = hidden_k, spread 0) trip the "
        "rule's raw condition, i.e. the true torque has left the calibrated band (or crossed "
        "the rule's limit): " + "; ".join(f"{rule} {t:.1f} s" for rule, t in onset.items())
        + ".",
        "- **Detection delay** = the first moment at or after the fault's first event at which "
        "the alarm is active, minus that onset (negative: noise carried it across early, or a "
        "false alarm was still standing when the fault began). Missed = never active before the "
        "scenario ends; missed seeds are left out of the median and quartiles.",
        "- **False alarms** = activations on the steady run plus activations before the fault's "
        "first event in the fault scenario, over those hours pooled over seeds. With none seen, "
        "the tables give the one-sided 95 % upper bound (≈ 3 / hours).",
        "- **Glitches.** `sensor_faults` (stuck torque, 5 × torque spikes on 2 % of samples, "
        f"NaN, dropouts, stuck pressure; default noise), {cfg.glitch_seeds} seeds per on-delay, "
        "through the full `Evaluator` with the on-delay set on all four rules and NaN dropped "
        "as the adapter base does; the scenario has no process fault, so any activation of "
        "these rules is a false alarm.",
        "- **Evaluation.** Each run is fed once to `Evaluator.step` (readings in time order, "
        "wall clock = event time) and every judgement of the four rules is recorded; each "
        "setting then replays `Evaluator._debounce` over that record (the judge's verdict does "
        "not depend on on-delay or deadband). Self-check: "
        f"{checked} activation lists from the full `Evaluator` with `rule_configs(overrides)` "
        f"(settings {', '.join(f'{on:g} s/{db:g}' for on, db in cfg.checks)}, seed 0, every "
        f"variant, steady cut to {cfg.check_steady_s:g} s) matched the replay exactly, and the "
        f"readings of {simulated} runs matched `simulate()` reading for reading.",
    ]


def reading_lines() -> list[str]:
    return [
        "- One panel per rule (column) and noise variant (row). Each line is one deadband; "
        "along it, the marker shape (and the label next to it) gives the on-delay. Down is "
        "faster detection, left is fewer false alarms: the best settings sit bottom-left. The "
        "black dashed ring is the rule's default setting, the red ring the recommended one.",
        "- The y value is the median detection delay over seeds; the whiskers and the shaded "
        "band give the 25th–75th percentiles. The x axis is symlog: the leftmost grid line is "
        "0 (no false alarm seen in the pooled healthy hours), linear up to the first decade.",
        "- In these rules the deadband is a clearing hysteresis only (`_above`/`_below`: an "
        "active alarm clears once the value is back past limit × (1 ∓ deadband)); it never "
        "changes when an alarm first trips. So lines of different deadbands share their y "
        "values and differ only in x, through fewer re-activations after a clear; where they "
        "coincide, the thinner (larger-deadband) line is drawn on top.",
    ]


def findings(study: Study) -> list[str]:
    cfg = study.cfg
    out = []
    for case in CASES:
        d = DEFAULT_RULES[case.rule]
        parts = []
        for noise in NOISES:
            cells = []
            for label, on, db in (("rule default", d.on_delay_s, d.deadband),
                                  ("no on-delay", cfg.on_delays_s[0], cfg.deadbands[0])):
                r = study.row(noise.name, case.rule, on, db)
                if r is not None:
                    cells.append(f"{label} ({on:g} s, {db:g}): {_fmt_delay(r)}, "
                                 f"{_fmt_fa(r)}/h")
            parts.append(f"`{noise.name}` noise: " + "; ".join(cells))
        best = study.recommend(case.rule)
        on_grid = d.on_delay_s in cfg.on_delays_s and d.deadband in cfg.deadbands
        if best is None:
            rec = "no setting tried meets the criterion"
        else:
            noisiest = max((r for r in study.rows if r.rule == case.rule
                            and (r.on_delay_s, r.deadband) == (best.on_delay_s, best.deadband)),
                           key=lambda r: r.false_alarms_per_h)
            alarms = (f"most false alarms on `{noisiest.noise}`, {_fmt_fa(noisiest)}/h"
                      if noisiest.false_alarms else
                      f"no false alarm on any variant (< {noisiest.fa_upper_per_h:.2f}/h)")
            rec = (f"**on-delay {best.on_delay_s:g} s, deadband {best.deadband:g}**: slowest on "
                   f"`{best.noise}`, {_fmt_delay(best)}; {alarms}")
        rec += (f" (rule default: on-delay {d.on_delay_s:g} s, deadband {d.deadband:g}"
                + ("" if on_grid else ", not on this grid") + ")")
        free = study.recommend(case.rule, floor_s=-math.inf)
        if free is not None and best is not None and free.on_delay_s < best.on_delay_s:
            rec += (f". Without the {MIN_ON_DELAY_S:g} s floor the data would pick on-delay "
                    f"{free.on_delay_s:g} s, deadband {free.deadband:g} ({_fmt_delay(free)} on "
                    f"`{free.noise}`), leaving one-sample glitches unguarded")
        out += [f"### `{case.rule}` on `{case.scenario}`", "",
                f"- Recommended: {rec}.", *(f"- {p}" for p in parts), ""]
    return out


def table_lines(study: Study) -> list[str]:
    """Per rule and variant: delay and false alarms by on-delay (deadband 0 and the largest),
    then the glitch counts."""
    cfg = study.cfg
    lines = []
    for db in dict.fromkeys((cfg.deadbands[0], cfg.deadbands[-1])):
        lines += [f"Deadband {db:g} — median delay [s] / false alarms per h:", "",
                  "| rule | noise | " + " | ".join(f"on {on:g} s" for on in cfg.on_delays_s)
                  + " |", "| --- | --- |" + " --- |" * len(cfg.on_delays_s)]
        for case in CASES:
            for noise in NOISES:
                cells = []
                for on in cfg.on_delays_s:
                    r = study.row(noise.name, case.rule, on, db)
                    if r is None:
                        cells.append("—")
                        continue
                    delay = ("missed" if math.isnan(r.median_delay_s)
                             else f"{r.median_delay_s:.1f}")
                    cells.append(f"{delay} / {r.false_alarms_per_h:.2g}")
                lines.append(f"| {case.rule} | {noise.name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"`sensor_faults` runs (of {cfg.glitch_seeds}) in which the rule went active, by "
              "on-delay (deadbands at their defaults):", "",
              "| rule | " + " | ".join(f"on {on:g} s" for on in cfg.on_delays_s) + " |",
              "| --- |" + " --- |" * len(cfg.on_delays_s)]
    for rule in RULES:
        lines.append(f"| {rule} | " + " | ".join(str(study.glitches.get((rule, on), 0))
                                                   for on in cfg.on_delays_s) + " |")
    return [*lines, ""]


def write_markdown(study: Study, seconds: float, path: Path) -> None:
    cfg = study.cfg
    lines = ["# Alarm tuning: detection delay against false-alarm rate", "",
             "Generated by `bench/tuning_chart.py`; numbers are from one run on the machine "
             "below.", "", *machine_lines(cfg, seconds), "",
             f"![tuning chart]({PNG_NAME})", "",
             "## Headline", "", *headline_lines(study), "",
             "## How to read the chart", "", *reading_lines(), "",
             "## Recommended settings", "",
             f"Criterion: on-delay ≥ {MIN_ON_DELAY_S:g} s (at 0 a single sample raises the "
             "alarm), nothing missed, at most "
             f"{FA_TARGET_PER_H:g} false alarms per hour on every noise variant, and no "
             "activation on the `sensor_faults` glitches; then the "
             "smallest worst-variant median delay (ties: the lower false-alarm rate, the "
             "deadband nearest the default, the shorter on-delay). Delays are median "
             "(quartiles); a false-alarm rate of 0 shows its 95 % upper bound. The white-noise "
             "variants alone would allow any on-delay ≥ 1 s; the feed-variability variant, an "
             "assumption, is what sets the model rules' recommendations.", "",
             *findings(study),
             "## Numbers", "", *table_lines(study),
             f"All rows: [`{CSV_NAME}`]({CSV_NAME}) (one row per noise variant, rule, on-delay "
             "and deadband).", "",
             "## Method", "", *method_lines(study), ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def print_summary(study: Study) -> None:
    for line in headline_lines(study):
        print(line)
    for case in CASES:
        best = study.recommend(case.rule)
        text = (f"on-delay {best.on_delay_s:g} s, deadband {best.deadband:g}: "
                f"{_fmt_delay(best)}, {_fmt_fa(best)} false alarms/h ({best.noise})"
                if best else "none meets the criterion")
        print(f"recommended {case.rule:<28} {text}")


# ------------------------------------------------------------------------------------ main


def parse_args(argv: list[str] | None) -> Config:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help="5 seeds, 20 min steady runs, a 3 × 2 grid (< 30 s; smoke test)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"output directory (default: {DEFAULT_OUT})")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per noise variant")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="worker processes (default: os.cpu_count())")
    args = parser.parse_args(argv)
    if args.seeds is not None and args.seeds < 1:
        parser.error("--seeds must be >= 1")
    if args.quick:
        return Config(True, args.seeds or 5, 1200.0, (0.0, 5.0, 30.0), (0.0, 0.05),
                      ((2.0, 0.05),), 600.0, 2, max(1, args.jobs), args.out)
    return Config(False, args.seeds or 30, 3600.0, (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0),
                  (0.0, 0.02, 0.05, 0.1), ((0.0, 0.0), (1.0, 0.02), (10.0, 0.1)), 1200.0, 5,
                  max(1, args.jobs), args.out)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    begun = time.perf_counter()
    results, onset, unit, glitches = run_all(cfg)
    study = Study(cfg, unit, onset, results, aggregate(results, cfg), glitches)
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(study.rows, cfg.out_dir / CSV_NAME)
    plot(study, cfg.out_dir / PNG_NAME)
    seconds = time.perf_counter() - begun
    write_markdown(study, seconds, cfg.out_dir / MD_NAME)
    print_summary(study)
    print(f"wrote {PNG_NAME}, {CSV_NAME}, {MD_NAME} to {cfg.out_dir} in {seconds:.0f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
