"""Simulated plant runs judged by the service's own evaluator, for the tuning study and the
alarm-quality benchmark.

Each seed is one feeder: 24 h of the simulator's ``material_wander`` baseline (the internal
friction angle and the reactor pressure wandering as real feedstock does) at 1 Hz, fed reading
by reading to :class:`service.alarms.evaluator.Evaluator` exactly as the engine feeds it (the
calibration from the first 30 minutes, ``bands.auto_calibrate_s``, and the band learned in event
time, all inside the evaluator). Every activation on that run is a false alarm. Faults start
from the same baseline at onsets spread over the learned part of the day
(:func:`adapters.simulator.on_wandering_baseline`): the evaluator is forked at the onset from
the healthy run (the readings before it are the same, which :func:`fault_run` checks), so an
alarm raised before the onset is one of the healthy run's false alarms, never a detection.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt

from adapters.simulator import (
    SCENARIOS,
    PlantConfig,
    Scenario,
    measure,
    on_wandering_baseline,
    plant_state,
    ramp,
    simulate,
)
from core.clock import to_us
from model import Scene, evaluate
from service.alarms.evaluator import Evaluator
from service.alarms.rules import PRESSURE, RULESET, SPEED, TORQUE, FeederContext, rule_configs
from service.demo import DEMO_MAX_PLUG_PRESSURE_PA

Array = npt.NDArray[np.float64]

CHANNELS = (TORQUE, PRESSURE, SPEED)
"""What the rules read, in the order of one sample (the simulator's order)"""
SAMPLE_RATE_HZ = 1.0
"""A plant historian's rate [Hz]"""
T0 = datetime(2024, 1, 1, tzinfo=UTC)
T0_US = to_us(T0)
DAY_S = 86400.0
CALIBRATE_S = 1800.0
"""``bands.auto_calibrate_s``: the feeder calibrates itself on its first 30 minutes [s]"""
BASELINE = "material_wander"
FIRST_ONSET_S = 8 * 3600.0
"""Faults start in [8 h, 22 h): after the band has learned (6 h of healthy buckets) [s]"""
ONSET_SPAN_S = 14 * 3600.0
ONSET_STEP_S = 37 * 60.0
"""Onsets of successive (seed, fault) pairs step by this, modulo the span [s]"""

DENSIFICATION_SLOW = Scenario(
    "densification_slow", "Healthy for 2 min, then the plug densifies over half an hour: torque "
    "grows geometrically to 25 × over 30 min, passing 95 % of rated after ~28 min, and seizes "
    "at the drive's torque limit.",
    (ramp(120.0, "densification", 25.0, over_s=1800.0, shape="geometric"),), 2040.0, 120.0,
    frozenset({"seizure_torque_above_model", "seizure_torque_high", "seizure_torque_high_high"}))


@dataclass(frozen=True)
class FaultCase:
    """A fault timeline and how long after its onset it is judged."""

    name: str
    scenario: Scenario
    after_s: float
    """Run this long after the onset (the scenario's own length past its first event) [s]"""

    @classmethod
    def of(cls, scenario: Scenario) -> FaultCase:
        first_s = min(e.at_s for e in scenario.events)
        return cls(scenario.name, scenario, scenario.duration_s - first_s)


FAULTS: dict[str, FaultCase] = {c.name: c for c in (
    FaultCase.of(DENSIFICATION_SLOW), FaultCase.of(SCENARIOS["densification_seizure"]),
    FaultCase.of(SCENARIOS["blown_plug"]), FaultCase.of(SCENARIOS["starved_feed"]))}


def onset_s(seed: int, fault_index: int, day_s: float = DAY_S) -> float:
    """When fault ``fault_index`` starts in seed ``seed``'s day (deterministic, spread over
    [8 h, 22 h), or up to an hour before the end of a shorter day) [s]."""
    span_s = min(ONSET_SPAN_S, day_s - FIRST_ONSET_S - 3600.0)
    if span_s <= 0:
        raise ValueError(f"a day of {day_s:g} s leaves no room for a fault after the band "
                         f"has learned ({FIRST_ONSET_S + 3600.0:g} s at least)")
    step = (seed * len(FAULTS) + fault_index) * ONSET_STEP_S
    return FIRST_ONSET_S + math.fmod(step, span_s)


def plant_config(seed: int) -> PlantConfig:
    return PlantConfig(seed=seed, sample_rate_hz=SAMPLE_RATE_HZ, channels=CHANNELS)


@dataclass(frozen=True)
class Columns:
    """One run as the rules receive it: sample times and each channel's reported values, with
    the true (noise-free) screw torque beside them."""

    t_us: list[int]
    values: dict[str, list[float]]
    true_torque_nm: Array


def readings(seed: int, scenario: Scenario, duration_s: float) -> Columns:
    """The plant's measured channels, exactly as ``simulate`` reports them (no sensor faults
    here: :func:`check_simulate` proves the equality on a run)."""
    config = plant_config(seed)
    state = plant_state(config, scenario, duration_s)
    measured = measure(config, state)
    t_us = [T0_US + round(s * 1e6) for s in state.t_s.tolist()]
    return Columns(t_us, {c: measured[c].tolist() for c in CHANNELS}, state.torque_nm)


def check_simulate(seed: int, scenario: Scenario, duration_s: float) -> int:
    """The columns are reading for reading what ``simulate`` yields; returns readings compared."""
    mine = readings(seed, scenario, duration_s)
    theirs = [(to_us(r.time), r.channel, r.value)
              for r in simulate(plant_config(seed), scenario, duration_s, T0)]
    flat = [(t, c, mine.values[c][i]) for i, t in enumerate(mine.t_us) for c in CHANNELS]
    if flat != theirs:
        raise AssertionError(f"readings differ from simulate() for seed {seed}")
    return len(flat)


def context(overrides: Mapping[str, Mapping[str, Any]] | None = None,
            auto_calibrate_s: float = CALIBRATE_S) -> FeederContext:
    """The service's view of the demo feeder (as ``service.alarms.engine.contexts`` builds it),
    calibrating itself on its first ``auto_calibrate_s``; ``overrides``: rule → fields."""
    config = PlantConfig()
    per_unit = evaluate(Scene(config.geometry, config.feedstock, 1.0)).per_unit
    return FeederContext(rated_torque_nm=config.rated_screw_torque_nm,
                         rated_speed_rad_s=config.rated_speed_rad_s,
                         max_plug_pressure_pa=DEMO_MAX_PLUG_PRESSURE_PA,
                         torque_per_pa=per_unit.torque_nm_per_pa.total_nm,
                         peak_ratio=per_unit.peak_pressure_ratio,
                         rules=rule_configs({"rules": dict(overrides or {})}),
                         feedstock_since_us=0, auto_calibrate_s=auto_calibrate_s)


Transition = tuple[str, int, bool]
"""(rule, event time [µs], active) of one debounced condition change"""


BandPoint = tuple[int, float, float | None, float | None, str | None]
"""(time [µs], measured / expected torque over the last minute, band lower, upper, mode)"""


def feed(evaluator: Evaluator, ctx: FeederContext, columns: Columns, start: int, stop: int,
         log: list[Transition], trace: list[BandPoint] | None = None) -> None:
    """Step samples [start, stop) through the evaluator (wall clock = event time, so no
    channel is ever stale), logging every condition change of an event-time rule; ``trace``
    gets the smoothed ratio and the band in force once a minute."""
    t_us, values = columns.t_us, [columns.values[c] for c in CHANNELS]
    every = round(60 * SAMPLE_RATE_HZ)
    for i in range(start, stop):
        ts = t_us[i]
        for channel, column in zip(CHANNELS, values, strict=True):
            for o in evaluator.step(ctx, channel, ts, column[i], ts):
                if o.kind == "condition":
                    log.append((o.rule, o.at_us, o.active))
        evaluator.learned.clear()
        if trace is not None and i % every == every - 1:
            trace.append(band_point(evaluator, ctx, columns, i - every + 1, i + 1))


def band_point(evaluator: Evaluator, ctx: FeederContext, columns: Columns, start: int,
               stop: int) -> BandPoint:
    calibration = evaluator.calibration
    ts = columns.t_us[stop - 1]
    if calibration is None or ctx.torque_per_pa is None:
        return ts, math.nan, None, None, None
    torque = float(np.mean(columns.values[TORQUE][start:stop]))
    pressure = float(np.mean(columns.values[PRESSURE][start:stop]))
    limits = evaluator.limits(ctx)
    return (ts, torque / (calibration.k * ctx.torque_per_pa * pressure), limits.lower,
            limits.upper, limits.mode)


def fork(evaluator: Evaluator) -> Evaluator:
    """An independent copy, through the state the engine stores."""
    return Evaluator.load(evaluator.dump(), evaluator.dump_learner())


@dataclass
class FaultRun:
    """One fault from a wandering baseline: what the alarms did after its onset."""

    fault: str
    onset_us: int
    standing: list[str]
    """Rules whose condition was already active at the onset (a false alarm still standing)"""
    transitions: list[Transition]
    """Condition changes from the onset on"""
    t_us: list[int]
    """Sample times from the onset on [µs]"""
    true_torque_nm: Array
    """The plant's true screw torque at those times [N·m]"""

    def first(self, rules: Sequence[str]) -> int | None:
        """First activation of any of ``rules`` at or after the onset [µs]."""
        times = [t for rule, t, active in self.transitions if active and rule in rules]
        return min(times) if times else None


@dataclass
class SeedRun:
    """A seed's healthy day and its faults."""

    seed: int
    healthy: list[Transition] = field(default_factory=list)
    faults: list[FaultRun] = field(default_factory=list)
    k_over_hidden: float = math.nan
    """The calibration the evaluator found / the plant's hidden k [-]"""
    band: tuple[float, float, str] | None = None
    """The band at the end of the day, relative to k (lower, upper, mode)"""
    compared: int = 0
    """Readings checked against simulate()"""
    trace: list[BandPoint] = field(default_factory=list)
    """The healthy day's smoothed ratio and band, once a minute (when asked for)"""


def run_seed(seed: int, overrides: Mapping[str, Mapping[str, Any]] | None = None,
             faults: Sequence[str] = tuple(FAULTS), day_s: float = DAY_S,
             check: bool = False, trace: bool = False) -> SeedRun:
    """The healthy day, forked at every fault's onset, and each fault judged from there."""
    ctx = context(overrides)
    baseline = SCENARIOS[BASELINE]
    day = readings(seed, baseline, day_s)
    onsets = sorted((round(onset_s(seed, list(FAULTS).index(f), day_s) * SAMPLE_RATE_HZ), f)
                    for f in faults)
    evaluator, result, done = Evaluator(), SeedRun(seed), 0
    forks: dict[str, tuple[int, Evaluator]] = {}
    points = result.trace if trace else None
    for index, name in onsets:
        if index >= len(day.t_us):
            continue
        feed(evaluator, ctx, day, done, index, result.healthy, points)
        done = index
        forks[name] = (index, fork(evaluator))
    feed(evaluator, ctx, day, done, len(day.t_us), result.healthy, points)
    for name, (index, forked) in forks.items():
        result.faults.append(fault_run(seed, name, index, forked, ctx, day))
    if evaluator.calibration is not None:
        result.k_over_hidden = evaluator.calibration.k / PlantConfig().hidden_k
        limits = evaluator.limits(ctx)
        result.band = (limits.lower, limits.upper, limits.mode)
    if check:
        result.compared = check_simulate(seed, baseline, min(day_s, 3600.0))
    return result


def seed_task(task: tuple[int, float]) -> SeedRun:
    """A seed at the rules' defaults, every fault; seed 0 also checked against ``simulate``
    and traced (a worker process's task: importable, so it can be sent to one)."""
    seed, day_s = task
    return run_seed(seed, day_s=day_s, check=seed == 0, trace=seed == 0)


def fault_run(seed: int, name: str, index: int, evaluator: Evaluator, ctx: FeederContext,
              day: Columns) -> FaultRun:
    """Fault ``name`` from sample ``index`` of the seed's day, judged by the forked evaluator."""
    case = FAULTS[name]
    at_s = index / SAMPLE_RATE_HZ
    plan = on_wandering_baseline(case.scenario, at_s, BASELINE)
    columns = readings(seed, plan, at_s + case.after_s)
    for channel in CHANNELS:  # the fork is only valid if the past is the same
        if columns.values[channel][:index] != day.values[channel][:index]:
            raise AssertionError(f"{name} seed {seed}: the run before the onset differs")
    standing = [rule for rule, active in evaluator.active.items()
                if active and rule in RULESET.process_rules]
    log: list[Transition] = []
    feed(evaluator, ctx, columns, index, len(columns.t_us), log)
    return FaultRun(name, columns.t_us[index], standing, log, columns.t_us[index:],
                    columns.true_torque_nm[index:])


def false_alarms(transitions: Sequence[Transition], rules: Sequence[str] | None = None) -> int:
    """Activations (of ``rules``, default every event-time rule) in a healthy run."""
    return sum(1 for rule, _, active in transitions if active and (rules is None or rule in rules))
