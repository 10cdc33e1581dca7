"""The simulated plant: determinism, the plant model, the instruments, and every scenario's alarm
signature through the service's own rules (service.alarms.rules.Evaluator)."""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from functools import cache
from itertools import pairwise

import numpy as np
import pytest

from adapters import AdapterConfigError, Reading, adapter_class
from adapters.base import AdapterOptions
from adapters.simulator import (
    PHI_WANDER_STD_DEG,
    PHI_WANDER_TAU_S,
    PRESSURE_WANDER_STD,
    PRESSURE_WANDER_TAU_S,
    SCENARIOS,
    WETTER_STOVER,
    PlantConfig,
    Scenario,
    SimulatorAdapter,
    fault,
    on_wandering_baseline,
    ornstein_uhlenbeck,
    plant_state,
    plant_torque_nm,
    ramp,
    simulate,
    wander,
)
from core.clock import to_us
from model import Feedstock, Scene, demo_scene, evaluate
from service.alarms.evaluator import Calibration, Evaluator
from service.alarms.rules import FeederContext, Outcome, rule_configs

T0 = datetime(2024, 1, 1, tzinfo=UTC)
CONFIG = PlantConfig()
RULE_CHANNELS = ("screw_torque_nm", "reactor_pressure_pa", "screw_speed_rad_s")
"""What the rules read (the service derives screw torque from motor_torque_pct itself)"""
MODEL_TORQUE_NM = evaluate(demo_scene()).torque.total_nm
"""The model (thesis Fig. 5.4 chain) for the demo feeder at 273 kPa, independent of the plant"""
EXPECTED_ALARMS: dict[str, frozenset[str]] = {
    "steady": frozenset(),
    "material_wander": frozenset(),
    "feedstock_change": frozenset({"seizure_torque_above_model"}),
    "densification_seizure": frozenset({"seizure_torque_above_model", "seizure_torque_high",
                                        "seizure_torque_high_high"}),
    "blown_plug": frozenset({"blowback_torque_below_model", "blowback_plug_loose",
                             "blowback_blown_plug"}),
    "starved_feed": frozenset({"blowback_torque_below_model", "blowback_plug_loose"}),
    "restart_full": frozenset({"seizure_torque_above_model", "seizure_torque_high"}),
    "sensor_faults": frozenset({"dq_flatline_screw_torque_nm",
                                "dq_flatline_reactor_pressure_pa"}),
    "bus_off": frozenset({"dq_stale_screw_torque_nm", "dq_stale_reactor_pressure_pa"}),
}
TOLERATED_EXTRA: dict[str, frozenset[str]] = {
    # the rules judge a flat line from the last change of value, so the first torque reading
    # after a gap makes reactor pressure look flat-lined for an instant, and a channel that
    # goes quiet alone is reported flat-lined as well as stale
    "bus_off": frozenset({"dq_flatline_reactor_pressure_pa"}),
}


@cache
def run(name: str, seed: int = 0) -> tuple[Reading, ...]:
    scenario = SCENARIOS[name]
    return tuple(simulate(replace(CONFIG, seed=seed), scenario, scenario.duration_s, T0))


def at_s(reading: Reading) -> float:
    return (reading.time - T0).total_seconds()


def series(readings: tuple[Reading, ...], channel: str) -> tuple[np.ndarray, np.ndarray]:
    picked = [(at_s(r), r.value) for r in readings if r.channel == channel]
    t, v = zip(*picked, strict=True)
    return np.array(t), np.array(v)


def context(feedstock: Feedstock, **changes: object) -> FeederContext:
    """The service's view of the feeder, built from the model as the service builds it."""
    result = evaluate(Scene(CONFIG.geometry, feedstock, CONFIG.reactor_pressure_pa))
    return FeederContext(rated_torque_nm=CONFIG.rated_screw_torque_nm,
                         rated_speed_rad_s=CONFIG.rated_speed_rad_s, max_plug_pressure_pa=None,
                         torque_per_pa=result.per_unit.torque_nm_per_pa.total_nm,
                         peak_ratio=result.per_unit.peak_pressure_ratio,
                         rules=rule_configs(None), **changes)  # type: ignore[arg-type]


def fit_k(readings: tuple[Reading, ...], until_s: float, torque_per_pa: float) -> float:
    """service.alarms.calibration's method: median over 10 s buckets of mean measured torque /
    (model torque per Pa × mean reactor pressure)."""
    buckets: dict[int, dict[str, list[float]]] = {}
    for r in readings:
        if at_s(r) < until_s and math.isfinite(r.value):
            buckets.setdefault(int(at_s(r) // 10), {}).setdefault(r.channel, []).append(r.value)
    return statistics.median(
        statistics.fmean(b["screw_torque_nm"])
        / (torque_per_pa * statistics.fmean(b["reactor_pressure_pa"])) for b in buckets.values())


def raised(readings: tuple[Reading, ...], ctx_at: Callable[[float], FeederContext],
           k: float | None = None) -> dict[str, float]:
    """Rule → when it first went active, feeding the readings as live traffic (the wall clock
    is event time; staleness checked every second; NaN dropped, as the adapter base does),
    with the calibration ``k`` in force from the start (None: the context's own)."""
    evaluator, t0_us = Evaluator(), to_us(T0)
    if k is not None:
        evaluator.calibrate(Calibration(k, 0.01, 60, t0_us), ctx_at(0.0))
    first: dict[str, float] = {}
    checked_us = t0_us
    for r in readings:
        if r.channel not in RULE_CHANNELS or not math.isfinite(r.value):
            continue
        ts_us = to_us(r.time)
        ctx = ctx_at((ts_us - t0_us) / 1e6)
        outcomes: list[Outcome] = []
        while checked_us + 1_000_000 <= ts_us:
            checked_us += 1_000_000
            outcomes += evaluator.check_stale(ctx, checked_us)
        outcomes += evaluator.step(ctx, r.channel, ts_us, r.value, ts_us)
        for o in outcomes:
            if o.kind == "condition" and o.active:
                first.setdefault(o.rule, (o.at_us - t0_us) / 1e6)
    return first


def calibrated(name: str) -> tuple[FeederContext, float]:
    """The context and k fitted on the scenario's healthy opening (checked ≈ hidden_k)."""
    ctx = context(CONFIG.feedstock)
    assert ctx.torque_per_pa is not None
    k = fit_k(run(name), SCENARIOS[name].healthy_s, ctx.torque_per_pa)
    assert k == pytest.approx(CONFIG.hidden_k, rel=0.01)
    return ctx, k


# ------------------------------------------------------------------------------ determinism


def test_same_seed_gives_identical_readings_and_another_seed_other_noise() -> None:
    a, b, c = (list(simulate(replace(CONFIG, seed=s), "steady", 60.0, T0)) for s in (7, 7, 8))
    assert a == b
    assert [(r.time, r.channel) for r in a] == [(r.time, r.channel) for r in c]
    differ = sum(x.value != y.value for x, y in zip(a, c, strict=True))
    assert differ > 0.5 * len(a)


def test_faults_compose_without_changing_the_noise_elsewhere() -> None:
    steady = Scenario("s", "steady")
    stuck = steady + Scenario("f", "stuck", (fault(10.0, "stuck", 5.0, "screw_torque_nm"),))
    plain, faulty = (list(simulate(CONFIG, s, 30.0, T0)) for s in (steady, stuck))
    changed = {at_s(x) for x, y in zip(plain, faulty, strict=True) if x != y}
    assert changed and all(10.0 <= t < 15.0 for t in changed)


def test_one_hour_of_four_channels_is_fast() -> None:
    began = time.perf_counter()
    count = sum(1 for _ in simulate(CONFIG, "steady", 3600.0, T0))
    assert count == 3600 * 10 * 4
    assert time.perf_counter() - began < 2.0


# ------------------------------------------------------------------------- the plant model


def test_plant_torque_is_hidden_k_times_the_model() -> None:
    assert plant_torque_nm(CONFIG, 2.73e5) == pytest.approx(0.3 * MODEL_TORQUE_NM, rel=1e-9)
    assert plant_torque_nm(CONFIG, 2.73e5, densification=2.0, starvation=0.5) == pytest.approx(
        0.3 * MODEL_TORQUE_NM, rel=1e-9)
    assert CONFIG.rated_screw_torque_nm == pytest.approx(95.0 * 25 * 0.92)


def test_steady_torque_mean_and_spread_match_hidden_k_times_model_within_noise() -> None:
    _, torque = series(run("steady"), "screw_torque_nm")
    true_nm = CONFIG.hidden_k * MODEL_TORQUE_NM
    # per-sample std: relative noise and the floor, plus per-mille rounding (uniform: Δ²/12)
    sigma = math.sqrt((CONFIG.torque_noise_rel * true_nm) ** 2
                      + CONFIG.torque_noise_floor_nm ** 2 + CONFIG.torque_step_nm ** 2 / 12)
    assert abs(torque.mean() - true_nm) < 4 * sigma / math.sqrt(len(torque))
    assert torque.std() == pytest.approx(sigma, rel=0.05)


@pytest.mark.parametrize("tau_s", [0.5, 1.0])
def test_a_reactor_pressure_step_reaches_63_percent_after_tau(tau_s: float) -> None:
    """A first-order lag reaches 1 - 1/e of a step after one time constant."""
    quiet = replace(CONFIG, tau_s=tau_s, torque_noise_rel=0.0, torque_noise_floor_nm=0.0,
                    torque_steps_per_rated=10**9)
    step = Scenario("step", "doubling", (ramp(60.0, "reactor_pressure_ratio", 2.0),))
    t, torque = series(tuple(simulate(quiet, step, 70.0, T0)), "screw_torque_nm")
    before, after = plant_torque_nm(quiet, 2.73e5), plant_torque_nm(quiet, 5.46e5)

    def fraction(at: float) -> float:
        return float((torque[np.isclose(t, at)][0] - before) / (after - before))

    assert fraction(59.9) == pytest.approx(0.0, abs=1e-6)
    assert fraction(60.0 + tau_s) == pytest.approx(1 - math.exp(-1), abs=0.005)
    assert fraction(60.0 + 3 * tau_s) == pytest.approx(1 - math.exp(-3), abs=0.005)


def test_torque_is_quantised_to_per_mille_of_rated_like_a_cia_402_drive() -> None:
    """CiA 402 reports torque actual value (0x6077) in per-mille of rated torque."""
    readings = run("steady")
    _, torque = series(readings, "screw_torque_nm")
    _, pct = series(readings, "motor_torque_pct")
    counts = torque / (CONFIG.rated_screw_torque_nm / 1000)
    assert np.allclose(counts, np.rint(counts), atol=1e-6)
    assert np.allclose(pct * 10, np.rint(pct * 10), atol=1e-6)
    assert np.allclose(torque, pct / 100 * CONFIG.rated_screw_torque_nm)
    assert len(np.unique(torque)) > 3
    _, pressure = series(readings, "reactor_pressure_pa")
    assert np.allclose(pressure / 100, np.rint(pressure / 100))


# --------------------------------------------------------------------------- the scenarios


def test_every_scenario_documents_the_signature_tested_here() -> None:
    assert {n: s.alarms for n, s in SCENARIOS.items()} == EXPECTED_ALARMS
    assert all(s.doc for s in SCENARIOS.values())


@pytest.mark.parametrize("name", [n for n in EXPECTED_ALARMS if n != "material_wander"])
def test_each_scenario_raises_its_signature_through_the_rules(name: str) -> None:
    ctx, k = calibrated(name)
    got = raised(run(name), lambda _: ctx, k)
    assert EXPECTED_ALARMS[name] <= set(got), got
    assert set(got) - EXPECTED_ALARMS[name] <= TOLERATED_EXTRA.get(name, frozenset()), got
    assert all(t >= SCENARIOS[name].healthy_s for t in got.values()), got


def test_a_feedstock_change_the_service_is_told_of_raises_nothing() -> None:
    old, k = calibrated("feedstock_change")
    new = context(WETTER_STOVER, feedstock_since_us=to_us(T0) + 210 * 1_000_000)
    assert raised(run("feedstock_change"), lambda t: old if t < 210.0 else new, k) == {}


def test_densification_rises_over_minutes_to_seizure() -> None:
    readings = run("densification_seizure")
    ctx, k = calibrated("densification_seizure")
    got = raised(readings, lambda _: ctx, k)
    # the calibrated band warns minutes before the rated-torque limits
    assert got["seizure_torque_high"] - got["seizure_torque_above_model"] > 300.0
    _, torque = series(readings, "screw_torque_nm")
    assert torque.max() > 0.95 * CONFIG.rated_screw_torque_nm
    _, speed = series(readings, "screw_speed_rad_s")
    assert abs(speed[-1]) < 0.05  # seized: the drive pushes at its limit, the screw stands


def test_a_blown_plug_dives_torque_and_reactor_pressure_within_a_second() -> None:
    readings = run("blown_plug")
    t, torque = series(readings, "screw_torque_nm")
    _, pressure = series(readings, "reactor_pressure_pa")
    before, after = (t >= 298.0) & (t < 300.0), np.isclose(t, 301.0)
    assert torque[after][0] < 0.4 * torque[before].mean()
    assert pressure[after][0] < 0.8 * pressure[before].mean()
    healthy = torque[t < 120].mean()
    assert torque[before].mean() == pytest.approx(0.35 * healthy, rel=0.05)  # loosened first


def test_starved_feed_torque_falls_to_40_percent_while_the_screw_runs() -> None:
    readings = run("starved_feed")
    t, torque = series(readings, "screw_torque_nm")
    _, pressure = series(readings, "reactor_pressure_pa")
    _, speed = series(readings, "screw_speed_rad_s")
    late = t >= 300
    expected = CONFIG.hidden_k * MODEL_TORQUE_NM / 2.73e5 * pressure[late]
    assert (torque[late] / expected).mean() == pytest.approx(0.4, abs=0.02)
    assert speed[late].min() > 0.9 * CONFIG.speed_rad_s


def test_restart_with_the_system_full_holds_high_torque_for_tens_of_seconds() -> None:
    t, torque = series(run("restart_full"), "screw_torque_nm")
    healthy = torque[t < 120].mean()
    assert abs(torque[(t > 125) & (t < 180)]).max() < 0.1 * healthy  # stopped
    high = t[(t >= 180) & (torque > 3 * healthy)]
    assert 20.0 < high.max() - high.min() < 90.0
    assert torque[t > 400].mean() == pytest.approx(healthy, rel=0.03)  # back to normal


def test_sensor_faults_produce_stuck_values_spikes_nan_and_dropouts() -> None:
    readings = run("sensor_faults")
    t, torque = series(readings, "screw_torque_nm")
    tp, pressure = series(readings, "reactor_pressure_pa")
    healthy = np.nanmedian(torque[t < 120])
    assert len(set(torque[(t >= 120) & (t < 170)])) == 1
    assert len(set(pressure[(tp >= 440) & (tp < 490)])) == 1
    spikes = (t >= 200) & (t < 260) & (torque > 3 * healthy)
    assert 3 <= spikes.sum() <= 30  # 2 % of 600 samples
    nan_share = np.isnan(pressure[(tp >= 280) & (tp < 340)]).mean()
    assert nan_share == pytest.approx(0.2, abs=0.06)
    assert np.isnan(torque[(t >= 290) & (t < 300)]).all()
    kept = ((t >= 360) & (t < 420)).sum() / 600
    assert kept == pytest.approx(0.7, abs=0.06)


def test_a_torque_fault_hits_both_channels_of_the_one_drive_reading() -> None:
    readings = run("sensor_faults")
    t, pct = series(readings, "motor_torque_pct")
    assert len(set(pct[(t >= 120) & (t < 170)])) == 1
    assert np.isnan(pct[(t >= 290) & (t < 300)]).all()
    stamps = {ch: {at_s(r) for r in readings if r.channel == ch and 360 <= at_s(r) < 420}
              for ch in ("screw_torque_nm", "motor_torque_pct")}
    assert stamps["screw_torque_nm"] == stamps["motor_torque_pct"]


def test_bus_off_emits_nothing_then_nothing_from_one_node() -> None:
    readings = run("bus_off")
    assert not [r for r in readings if 120.0 <= at_s(r) < 180.0]
    quiet = [r for r in readings if 240.0 <= at_s(r) < 290.0]
    assert quiet and "reactor_pressure_pa" not in {r.channel for r in quiet}
    assert {"screw_torque_nm", "screw_speed_rad_s"} <= {r.channel for r in quiet}


# ---------------------------------------------------------------------- material wander

WANDER_CONFIG = PlantConfig(sample_rate_hz=1.0, channels=RULE_CHANNELS)
"""A plant historian's 1 Hz: a day of it is quick to judge"""


def test_an_ornstein_uhlenbeck_path_has_its_spread_and_correlation_time() -> None:
    """Stationary OU: Var = std², autocorrelation at lag τ = e^-1 (tolerance: 200 correlation
    times give about ±10 % on the std and ±0.1 on the correlation)."""
    path = ornstein_uhlenbeck(200_000, 1.0, 2.0, 1000.0,
                              np.random.default_rng(5))
    assert path.std() == pytest.approx(2.0, rel=0.1)
    lag = 1000
    corr = np.corrcoef(path[:-lag], path[lag:])[0, 1]
    assert corr == pytest.approx(math.exp(-1.0), abs=0.1)
    shorter = ornstein_uhlenbeck(500, 1.0, 2.0, 1000.0, np.random.default_rng(5))
    assert np.array_equal(shorter, path[:500])  # a prefix of the longer path


def test_material_wander_moves_torque_as_the_model_says_a_few_degrees_would() -> None:
    """The internal friction angle wanders with spread σ_φ: the log of true torque / (k ×
    model at the nominal φ_i × reactor pressure) then has spread |d ln T / d φ_i| × σ_φ, the
    model's own sensitivity (central difference at 50°; linearisation, tolerance 15 %), and
    the reactor pressure's log has its own spread (10 %)."""
    state = plant_state(WANDER_CONFIG, SCENARIOS["material_wander"], 86400.0)
    unit = evaluate(Scene(CONFIG.geometry, CONFIG.feedstock, 1.0)).torque.total_nm
    ratio = state.torque_nm / (CONFIG.hidden_k * unit * state.reactor_pressure_pa)

    def torque_at(phi_deg: float) -> float:
        fs = Feedstock(CONFIG.feedstock.wall_friction_angle_deg, phi_deg)
        return float(evaluate(Scene(CONFIG.geometry, fs, 1.0)).torque.total_nm)

    sensitivity = abs(math.log(torque_at(50.5) / torque_at(49.5)))  # per degree
    assert np.log(ratio).std() == pytest.approx(sensitivity * PHI_WANDER_STD_DEG, rel=0.15)
    assert ratio.min() > 0.6 and ratio.max() < 1.6  # tens of per cent, not a fault
    log_p = np.log(state.reactor_pressure_pa / CONFIG.reactor_pressure_pa)
    assert log_p.std() == pytest.approx(PRESSURE_WANDER_STD, rel=0.1)
    lag = int(PRESSURE_WANDER_TAU_S)
    assert np.corrcoef(log_p[:-lag], log_p[lag:])[0, 1] == pytest.approx(math.exp(-1), abs=0.15)
    assert PHI_WANDER_TAU_S == 600.0


def test_a_fault_starts_from_the_wandering_baseline_it_was_forked_from() -> None:
    """on_wandering_baseline: the run is the baseline, reading for reading, until the fault's
    onset; then the fault's own timeline, shifted."""
    onset_s = 5000.0
    plan = on_wandering_baseline("starved_feed", onset_s)
    assert min(e.at_s for e in plan.events if e.kind != "wander") == onset_s
    faulty = list(simulate(WANDER_CONFIG, plan, onset_s + 200.0, T0))
    base = list(simulate(WANDER_CONFIG, "material_wander", onset_s + 200.0, T0))
    before = [r for r in faulty if at_s(r) <= onset_s]
    assert before == [r for r in base if at_s(r) <= onset_s]
    late = [(x.value, y.value) for x, y in zip(faulty, base, strict=True)
            if x.channel == "screw_torque_nm" and at_s(x) >= onset_s + 150.0]
    assert all(f < 0.6 * b for f, b in late)  # starved: torque well below the baseline's
    with pytest.raises(AdapterConfigError, match="at_s"):
        on_wandering_baseline("starved_feed", 60.0)
    with pytest.raises(AdapterConfigError, match="quantity"):
        wander(0.0, "viscosity", 1.0, 10.0)


def test_a_day_of_wandering_material_raises_nothing_once_the_band_has_learned() -> None:
    """24 h at 1 Hz through the rules, the feeder calibrating itself on its first 30 min and
    learning its band in event time, as the service does: no alarm at all, and a learned band
    that holds what the material did."""
    ctx = context(CONFIG.feedstock, auto_calibrate_s=1800.0)
    readings = tuple(simulate(WANDER_CONFIG, "material_wander", 86400.0, T0))
    evaluator, t0_us = Evaluator(), to_us(T0)
    activations = []
    for r in readings:
        ts = to_us(r.time)
        activations += [o for o in evaluator.step(ctx, r.channel, ts, r.value, ts)
                        if o.kind == "condition" and o.active]
    assert activations == []
    assert evaluator.calibration is not None and evaluator.calibration.effective_us == \
        t0_us + 1800 * 1_000_000
    band = evaluator.limits(ctx)
    assert band.mode == "learned" and band.lower < 0.8 and band.upper > 1.25


# ----------------------------------------------------------------------------- the adapter


class ListSink:
    def __init__(self) -> None:
        self.readings: list[Reading] = []

    def __call__(self, readings: Sequence[Reading]) -> None:
        self.readings.extend(readings)


def test_the_registry_loads_the_simulator() -> None:
    assert adapter_class("simulator") is SimulatorAdapter


def test_unpaced_adapter_emits_every_finite_reading_and_counts_nan_as_invalid() -> None:
    sink = ListSink()
    adapter = SimulatorAdapter(sink, AdapterOptions(batch_size=1000), config=CONFIG,
                               scenario="sensor_faults", duration_s=540.0, start=T0, speed=0)
    counters = adapter.run()
    everything = run("sensor_faults")
    nan = [r for r in everything if math.isnan(r.value)]
    assert nan and counters["invalid_value"] == len(nan)
    assert sink.readings == [r for r in everything if not math.isnan(r.value)]
    assert counters["emitted"] == len(everything) - len(nan)
    assert adapter.receive(0.1) is None


def test_unpaced_batches_never_split_a_sample() -> None:
    adapter = SimulatorAdapter(ListSink(), AdapterOptions(batch_size=7), config=CONFIG,
                               scenario="sensor_faults", duration_s=60.0, start=T0, speed=0)
    adapter.open()
    batches = []
    while (got := adapter.receive(0.1)) is not None:
        batches.append(got)
    assert all(len(b) >= 7 for b in batches[:-1])
    assert all(a[-1].time != b[0].time for a, b in pairwise(batches))


def test_paced_adapter_releases_readings_as_simulated_time_comes() -> None:
    sink = ListSink()
    adapter = SimulatorAdapter(sink, config=CONFIG, scenario="steady", duration_s=3.0,
                               speed=10.0)
    adapter.open()
    first = adapter.receive(0.01)
    assert first is not None and len(first) < 40  # not everything at once
    began = time.monotonic()
    adapter.run()
    elapsed = time.monotonic() - began
    assert len(first) + len(sink.readings) == 3 * 10 * 4
    assert 0.15 < elapsed < 3.0  # 0.3 s of wall time at speed 10, with generous slack
    now = datetime.now(UTC) + timedelta(seconds=1)
    assert all(r.time <= now for r in sink.readings)  # never ahead of the wall clock


def test_bad_configuration_is_refused_with_the_field_named() -> None:
    with pytest.raises(AdapterConfigError, match="channels"):
        PlantConfig(channels=("plug_pressure_pa",))
    with pytest.raises(AdapterConfigError, match="scenario"):
        SimulatorAdapter(ListSink(), config=CONFIG, scenario="nope", duration_s=1.0)
    with pytest.raises(AdapterConfigError, match="speed"):
        SimulatorAdapter(ListSink(), config=CONFIG, scenario="steady", duration_s=1.0,
                         speed=-1.0)
    with pytest.raises(AdapterConfigError, match="start"):
        list(simulate(CONFIG, "steady", 1.0, datetime(2024, 1, 1)))
