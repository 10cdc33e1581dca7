"""The band learned from the feeder's own healthy variability (service.alarms.band through the
evaluator, in event time, no database): learning time, floor and ceiling, exclusions, the guard
against learning a developing fault, freeze / reset / override, the calibration from the first
healthy seconds."""

from __future__ import annotations

import json
import math
from collections.abc import Callable

import pytest

from service.alarms.band import (
    CALIBRATION_BUCKET_S,
    CEILING_ABOVE,
    CEILING_BELOW,
    EXTRAPOLATE,
    FEEDSTOCK_SETTLE_S,
    HOLD_S,
    LEARN_TIME_S,
    PROVISIONAL_FACTOR,
    SMOOTH_S,
    STARTUP_S,
    BandLearner,
    BandStats,
    band_limits,
    band_stats,
    fit_ratios,
)
from service.alarms.evaluator import Calibration, Evaluator
from service.alarms.rules import FeederContext, rule_configs

S = 1_000_000
TORQUE_PER_PA = 1.2e-3
PRESSURE_PA = 2e5
K = 0.25
EXPECTED_NM = K * TORQUE_PER_PA * PRESSURE_PA
"""60 N·m"""
HOUR_S = 3600


def context(feedstock_since_us: int | None = None,
            auto_calibrate_s: float | None = None) -> FeederContext:
    return FeederContext(rated_torque_nm=2000.0, rated_speed_rad_s=6.0,
                         max_plug_pressure_pa=None, torque_per_pa=TORQUE_PER_PA,
                         peak_ratio=8.6, rules=rule_configs(None),
                         feedstock_since_us=feedstock_since_us,
                         auto_calibrate_s=auto_calibrate_s)


def calibrated(ctx: FeederContext) -> Evaluator:
    ev = Evaluator()
    ev.calibrate(Calibration(K, 0.01, 60, 0), ctx)
    return ev


def run(ev: Evaluator, ctx: FeederContext, start_s: int, end_s: int,
        ratio: Callable[[int], float], speed: Callable[[int], float] = lambda t: 5.0,
        activations: list[tuple[str, int]] | None = None) -> None:
    """1 Hz pressure, speed and torque = expected × ratio(t) (× a 1 % ripple)."""
    for t in range(start_s, end_s):
        ts = t * S
        ripple = 1.0 + 0.01 * ((t % 5) - 2) / 2
        for channel, value in (("reactor_pressure_pa", PRESSURE_PA + (t % 3)),
                               ("screw_speed_rad_s", speed(t)),
                               ("screw_torque_nm", EXPECTED_NM * ratio(t) * ripple)):
            for o in ev.step(ctx, channel, ts, value, ts):
                if activations is not None and o.kind == "condition" and o.active:
                    activations.append((o.rule, o.at_us))


def wave(amplitude: float, period_s: float = 1800.0) -> Callable[[int], float]:
    """A healthy ratio moving by ± ``amplitude`` around k (material variability)."""
    return lambda t: 1.0 + amplitude * math.sin(2 * math.pi * t / period_s)


LEARNED_BY_S = int(LEARN_TIME_S + HOLD_S + 2 * SMOOTH_S)
"""Healthy running after which the band must be learned [s]"""


def test_the_band_is_provisional_until_the_learning_time_then_learned() -> None:
    ctx = context()
    ev = calibrated(ctx)
    assert ev.limits(ctx).mode == "provisional"
    assert ev.limits(ctx).upper == pytest.approx(PROVISIONAL_FACTOR)
    run(ev, ctx, 0, int(LEARN_TIME_S), wave(0.1))
    assert ev.limits(ctx).mode == "provisional"  # held buckets wait HOLD_S
    run(ev, ctx, int(LEARN_TIME_S), LEARNED_BY_S, wave(0.1))
    band, stats = ev.limits(ctx), ev.learner.stats
    assert band.mode == "learned" and stats is not None
    assert stats.samples * SMOOTH_S >= LEARN_TIME_S
    # the band is the learned quantiles extrapolated in log space, relative to k
    centre = math.log(stats.median)
    assert band.upper == pytest.approx(
        math.exp(centre + EXTRAPOLATE * (math.log(stats.q_high) - centre)) / K)
    assert band.lower == pytest.approx(
        math.exp(centre - EXTRAPOLATE * (centre - math.log(stats.q_low))) / K)
    assert 0.9 * 0.1 < stats.q_high / K - 1.0 < 0.1  # the 95 % quantile of a ±10 % sine
    assert band.lower < 0.9 and band.upper > 1.1  # wider than what was seen


def test_the_band_reflects_the_feeders_own_variability_within_floor_and_ceiling() -> None:
    """A steady feeder gets the floor (±10 %), a wandering one a band as wide as its wander
    needs, and no feeder a band past the ceiling."""
    bands = {}
    for name, ratio in (("steady", wave(0.0)), ("wander", wave(0.15)), ("wild", wave(0.6))):
        ctx = context()
        ev = calibrated(ctx)
        run(ev, ctx, 0, LEARNED_BY_S, ratio)
        bands[name] = ev.limits(ctx)
        assert bands[name].mode == "learned" or name == "wild"
    floor = rule_configs(None)["seizure_torque_above_model"].limit
    assert bands["steady"].upper == pytest.approx(1 + floor)
    assert bands["steady"].lower == pytest.approx(1 - floor)
    assert bands["wander"].upper > 1.15 * 1.2 and bands["wander"].lower < 0.85 / 1.2
    assert bands["wild"].upper <= 1 + CEILING_ABOVE and bands["wild"].lower >= 1 - CEILING_BELOW


def test_band_limits_keep_floor_and_ceiling() -> None:
    narrow = BandStats(400, True, 0.2499, 0.25, 0.2501, 0, 1)
    wide = BandStats(400, True, 0.05, 0.25, 2.0, 0, 1)
    n = band_limits(narrow, K, 0.01, 0.1, 0.2)
    assert n.mode == "learned"
    assert (n.lower, n.upper) == pytest.approx((0.8, 1.1))
    w = band_limits(wide, K, 0.01, 0.1, 0.1, frozen=True)
    assert (w.lower, w.upper, w.mode) == (1 - CEILING_BELOW, 1 + CEILING_ABOVE, "frozen")
    o = band_limits(wide, K, 0.01, 0.1, 0.1, override=(0.7, 1.8))
    assert (o.lower, o.upper, o.mode) == (0.7, 1.8, "override")


def test_the_learner_does_not_follow_a_developing_fault_into_the_band() -> None:
    """The guard: a densifying plug raises the ratio and keeps raising it. Its buckets are held
    HOLD_S, learned only while the ratio is back in the healthy core, and dropped when its
    alarm activates: nothing of it beyond the healthy core is learned, and the band is what it
    was. The same buckets offered to a learner without the guard move the band up."""
    ctx = context()
    ev = calibrated(ctx)
    run(ev, ctx, 0, LEARNED_BY_S, wave(0.1))
    before, core = ev.limits(ctx), ev.learner.stats
    assert core is not None
    onset_s = LEARNED_BY_S
    slope_per_s = 0.3 / HOUR_S  # +30 %/h: inside the band for about an hour

    def densifying(t: int) -> float:
        return wave(0.1)(t) + slope_per_s * (t - onset_s)

    cross_s = onset_s + int((before.upper - 1.1) / slope_per_s)
    activations: list[tuple[str, int]] = []
    run(ev, ctx, onset_s, cross_s, densifying, activations=activations)
    assert not activations and ev.learner.held  # inside the band: held, not yet alarmed
    run(ev, ctx, cross_s, cross_s + 3600, densifying, activations=activations)
    assert "seizure_torque_above_model" in {rule for rule, _ in activations}
    assert not ev.learner.held  # the activation dropped them
    fault_end_s = cross_s + 3600
    run(ev, ctx, fault_end_s, fault_end_s + 2 * HOUR_S, wave(0.1))
    learned_fault = [r for s, r in ev.learner.history if onset_s * S <= s < fault_end_s * S]
    assert all(r <= core.q_high for r in learned_fault)
    after = ev.limits(ctx)
    assert after.upper == pytest.approx(before.upper, abs=0.02)
    naive = BandLearner([(s, r) for s, r in ev.learner.history if s < onset_s * S])
    for t in range(onset_s, fault_end_s, int(SMOOTH_S)):
        naive.offer(t * S, K * densifying(t))
    naive.advance((fault_end_s + int(HOLD_S) + 120) * S)
    assert naive.stats is not None and ev.learner.stats is not None
    assert naive.stats.q_high > ev.learner.stats.q_high * 1.02


def test_start_ups_and_feedstock_changes_are_not_learned() -> None:
    stop_s, start_s = 2 * HOUR_S, 2 * HOUR_S + 300
    change_s = 4 * HOUR_S
    ctx = context()
    ev = calibrated(ctx)
    run(ev, ctx, 0, change_s, wave(0.05),
        speed=lambda t: 0.0 if stop_s <= t < start_s else 5.0)
    changed = context(feedstock_since_us=change_s * S)
    run(ev, changed, change_s, change_s + int(HOLD_S + FEEDSTOCK_SETTLE_S) + 300, wave(0.05))
    starts = {s // S for s, _ in ev.learner.history} | {s // S for s, _ in ev.learner.held}
    assert not {s for s in starts if stop_s - SMOOTH_S < s < start_s + STARTUP_S}
    assert not {s for s in starts if change_s <= s < change_s + FEEDSTOCK_SETTLE_S}
    assert {s for s in starts if start_s + STARTUP_S <= s < change_s}  # learning resumed
    assert {s for s in starts if s >= change_s + FEEDSTOCK_SETTLE_S}


def test_freeze_reset_and_override() -> None:
    ctx = context()
    ev = calibrated(ctx)
    run(ev, ctx, 0, LEARNED_BY_S, wave(0.1))
    learned = ev.limits(ctx)
    ev.learner.set_frozen(True)
    frozen = ev.limits(ctx)
    assert frozen.mode == "frozen" and (frozen.lower, frozen.upper) == (learned.lower,
                                                                          learned.upper)
    history = list(ev.learner.history)
    run(ev, ctx, LEARNED_BY_S, LEARNED_BY_S + HOUR_S, wave(0.1))
    assert ev.learner.history == history and not ev.learner.held  # nothing more learned
    ev.learner.set_override((0.8, 1.25))
    assert (ev.limits(ctx).lower, ev.limits(ctx).upper, ev.limits(ctx).mode) == (
        0.8, 1.25, "override")
    activations: list[tuple[str, int]] = []
    run(ev, ctx, LEARNED_BY_S + HOUR_S, LEARNED_BY_S + HOUR_S + 60, lambda t: 1.3,
        activations=activations)
    assert ("seizure_torque_above_model" in {r for r, _ in activations})  # judged on the override
    ev.learner.reset()
    ev.learner.set_override(None)
    assert ev.limits(ctx).mode == "provisional" and not ev.learner.history
    again = BandLearner.load(json.loads(json.dumps(ev.learner.dump())))
    assert again.dump() == ev.learner.dump()


def test_history_is_kept_over_the_learning_window_only() -> None:
    learner = BandLearner()
    hold_us = int(HOLD_S * 1e6)
    for minute in range(int(30 * HOUR_S / SMOOTH_S)):
        start = minute * int(SMOOTH_S) * S
        learner.offer(start, 0.25)
        learner.advance(start + int(SMOOTH_S) * S)
    assert learner.stats is not None
    span_s = (learner.history[-1][0] - learner.history[0][0]) / 1e6
    # the last 24 h of event time, less the buckets still held
    assert span_s == pytest.approx(24 * HOUR_S - HOLD_S - SMOOTH_S, abs=SMOOTH_S)
    assert learner.history[-1][0] <= 30 * HOUR_S * S - hold_us
    assert band_stats(learner.history) == learner.stats


def test_the_first_healthy_seconds_calibrate_in_event_time() -> None:
    """bands.auto_calibrate_s: the calibration holds from the reading that completes the
    window, wherever a batch boundary falls."""
    ctx = context(auto_calibrate_s=120.0)
    ev = Evaluator()
    run(ev, ctx, 0, 125, wave(0.0))
    assert ev.calibration is not None
    (learned,) = [item for item in ev.learned if item.kind == "calibration"]
    assert learned.start_us == 0 and learned.end_us == 120 * S
    assert learned.at_us == 120 * S  # the first reading of the bucket after the window
    assert ev.calibration.k == pytest.approx(K, rel=5e-3)
    assert learned.fit is not None and learned.fit.samples == 120 / CALIBRATION_BUCKET_S
    assert fit_ratios([0.3] * 4) is None  # too few buckets
