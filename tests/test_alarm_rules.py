"""The alarm rules as data, the debounce and the ISA-18.2 lifecycle, without a database (pure)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from service.alarms import lifecycle
from service.alarms.debounce import debounce, hysteresis, wanted
from service.alarms.evaluator import Calibration, Evaluator, RuleError
from service.alarms.rules import (
    CATEGORIES,
    DEFAULT_RULES,
    DEPENDS,
    JUDGES,
    MODEL_RULES,
    PRIORITIES,
    RULES,
    RULESET,
    UNJUDGED,
    FeederContext,
    Judgement,
    Outcome,
    Rule,
    RuleConfig,
    RuleSet,
    rule_configs,
)

RATED_NM = 2000.0
S = 1_000_000  # one second [µs]
K, SPREAD = 0.25, 0.02
EXPECTED_NM = K * 1.2e-3 * 2e5
"""k × torque per Pa × reactor pressure = 60 N·m"""


def context(overrides: dict[str, object] | None = None,
            ruleset: RuleSet | None = None) -> FeederContext:
    return FeederContext(rated_torque_nm=RATED_NM, rated_speed_rad_s=6.0,
                         max_plug_pressure_pa=5e6, torque_per_pa=1.2e-3, peak_ratio=8.6,
                         rules=(ruleset or RULESET).configs(overrides), ruleset=ruleset)


def calibrated(ctx: FeederContext) -> Evaluator:
    ev = Evaluator()
    ev.calibrate(Calibration(K, SPREAD, 60, 0), ctx)
    return ev


def feed(ev: Evaluator, ctx: FeederContext,
         rows: Sequence[tuple[float, str, float]]) -> list[Outcome]:
    out: list[Outcome] = []
    for t_s, channel, value in rows:
        out += ev.step(ctx, channel, int(t_s * S), value, wall_us=int(t_s * S))
    return out


def conditions(outcomes: list[Outcome], rule: str) -> list[tuple[float, bool]]:
    return [(o.at_us / S, o.active) for o in outcomes if o.rule == rule and o.kind == "condition"]


# ------------------------------------------------------------------------ rules as data


def test_every_table_is_derived_from_the_one_list_of_rules() -> None:
    assert list(DEFAULT_RULES) == [r.name for r in RULES]
    assert {r.name: r.config for r in RULES} == DEFAULT_RULES
    assert {r.name: r.depends for r in RULES if r.depends is not None} == DEPENDS
    assert set(JUDGES) == {r.name for r in RULES if r.judge is not None}
    assert tuple(r.name for r in RULES if r.uses_model) == MODEL_RULES
    assert set(RULESET.suppressors) == {"dq_flatline_screw_torque_nm",
                                        "dq_flatline_reactor_pressure_pa",
                                        "dq_stale_screw_torque_nm",
                                        "dq_stale_reactor_pressure_pa"}
    assert {r.name for r in RULESET.wall_rules} == {"dq_stale_screw_torque_nm",
                                                    "dq_stale_reactor_pressure_pa"}
    # a plan holds exactly the rules whose verdict a reading of the channel can change
    torque_plan = {step.rule for step in RULESET.plans["screw_torque_nm"]}
    speed_plan = {step.rule for step in RULESET.plans["screw_speed_rad_s"]}
    assert "blowback_plug_loose" in speed_plan and "seizure_torque_high" not in speed_plan
    assert {"seizure_torque_high", "dq_flatline_reactor_pressure_pa"} <= torque_plan


@pytest.mark.parametrize("rule", RULES, ids=lambda r: r.name)
def test_every_rule_is_described_completely(rule: Rule) -> None:
    assert rule.config.priority in PRIORITIES and rule.category in CATEGORIES
    assert rule.clock in ("event", "wall") and rule.limit_means.endswith("]")
    low, high = rule.limit_range
    assert low <= rule.config.limit <= high
    assert (rule.hazard is not None) == (rule.category == "process")


def test_a_rule_added_to_the_list_is_judged_with_no_other_table_touched() -> None:
    """Rules as data: a new record is all a new rule needs."""
    def torque_odd(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
        torque = s.value("screw_torque_nm")
        if torque is None:
            return UNJUDGED
        return Judgement(torque > config.limit, torque <= config.limit, torque, config.limit,
                         "screw torque", "N·m")

    extra = Rule("seizure_test_rule", "Test rule", replace(
        DEFAULT_RULES["seizure_torque_high"], on_delay_s=0.0, limit=100.0),
        "screw torque [N·m]", "process", "seizure", torque_odd, ("screw_torque_nm",))
    ruleset = RuleSet((*RULES, extra))
    ctx = context(ruleset=ruleset)
    out = feed(Evaluator(), ctx, [(0, "screw_torque_nm", 50.0), (1, "screw_torque_nm", 150.0)])
    assert conditions(out, "seizure_test_rule") == [(1.0, True)]
    assert "seizure_test_rule" in ruleset.process_rules and "seizure_test_rule" not in RULESET.rules


def test_a_judge_that_raises_is_named() -> None:
    def broken(s: Evaluator, ctx: FeederContext, config: RuleConfig) -> Judgement:
        raise ZeroDivisionError("division by zero")

    ruleset = RuleSet((*RULES, Rule("seizure_broken", "Broken", DEFAULT_RULES[
        "seizure_torque_high"], "[-]", "process", "seizure", broken, ("screw_torque_nm",))))
    with pytest.raises(RuleError, match="rule seizure_broken raised ZeroDivisionError") as info:
        feed(Evaluator(), context(ruleset=ruleset), [(0, "screw_torque_nm", 50.0)])
    assert info.value.rule == "seizure_broken"


def test_overrides_change_one_field_of_one_rule() -> None:
    rules = rule_configs({"rules": {"seizure_torque_high": {"limit": 0.7, "on_delay_s": 0}}})
    assert rules["seizure_torque_high"].limit == 0.7
    assert rules["seizure_torque_high"].priority == DEFAULT_RULES["seizure_torque_high"].priority
    assert rules["seizure_torque_high_high"] is DEFAULT_RULES["seizure_torque_high_high"]


# ------------------------------------------------------------------------------ debounce


def test_torque_high_obeys_on_delay_off_delay_and_deadband() -> None:
    """Limit 0.8 × 2000 = 1600 N·m; on-delay 2 s, off-delay 5 s, deadband 5 % (clear < 1520)."""
    ev, ctx = Evaluator(), context()
    rows: list[tuple[float, str, float]] = [(0, "reactor_pressure_pa", 2e5)]
    rows += [(t, "screw_torque_nm", 1700.0) for t in (1.0, 2.0, 2.9)]   # 1.9 s: not yet
    rows += [(t, "screw_torque_nm", 1500.0) for t in (3.0,)]          # a dip resets the delay
    rows += [(t, "screw_torque_nm", 1700.0) for t in (4.0, 5.0, 6.0)]  # ≥ 2 s: activates at 6
    rows += [(t, "screw_torque_nm", 1580.0) for t in (7.0, 20.0)]      # inside deadband: stays
    rows += [(t, "screw_torque_nm", 1500.0) for t in (21.0, 25.0, 26.0)]  # clears 5 s later
    assert conditions(feed(ev, ctx, rows), "seizure_torque_high") == [(6.0, True), (26.0, False)]


def _judgements() -> st.SearchStrategy[list[tuple[int, bool | None, bool | None]]]:
    """(time step [s], tripped, cleared) sequences; cleared implies not tripped."""
    verdict = st.sampled_from([(True, False), (False, False), (False, True), (None, None)])
    return st.lists(st.tuples(st.integers(1, 4), verdict), min_size=1, max_size=60).map(
        lambda steps: [(dt, v[0], v[1]) for dt, v in steps])


@given(_judgements(), st.sampled_from([0.0, 1.0, 3.0]), st.sampled_from([0.0, 2.0, 5.0]))
def test_debounce_needs_calling_only_where_the_verdict_changes_and_at_deadlines(
        steps: list[tuple[int, bool | None, bool | None]], on_s: float, off_s: float) -> None:
    """A vectorised evaluation may call the debounce only where the verdict changes and at
    deadlines; that must give what calling it at every judgement gives (idempotence)."""
    times = []
    t = 0
    for dt, _, _ in steps:
        t += dt
        times.append(t * S)
    every = []
    active, since = False, None
    for now, (_, tripped, cleared) in zip(times, steps, strict=True):
        was = active
        active, since = debounce(active, since, wanted(active, tripped, cleared), now, on_s,
                                 off_s)
        if active != was:
            every.append((now, active))
    sparse = []
    active, since, previous = False, None, None
    for i, (now, (_, tripped, cleared)) in enumerate(zip(times, steps, strict=True)):
        wants = wanted(active, tripped, cleared)
        due = since is not None and wants is not None and \
            now - since >= (on_s if wants else off_s) * S
        if i == 0 or wants != previous or due:
            was = active
            active, since = debounce(active, since, wants, now, on_s, off_s)
            if active != was:
                sparse.append((now, active))
        previous = wants
    assert sparse == every


def test_hysteresis_mirrors_for_low_limits() -> None:
    assert hysteresis(95.0, 100.0, 0.05, above=False) == (True, False)
    assert hysteresis(104.0, 100.0, 0.05, above=False) == (False, False)
    assert hysteresis(106.0, 100.0, 0.05, above=False) == (False, True)


def test_rules_run_in_event_time_whatever_the_arrival_speed() -> None:
    """The same readings fed with wall clocks 1000× faster give the same transitions."""
    rows = [(t * 0.5, "screw_torque_nm", 1900.0 if 10 <= t < 30 else 1000.0) for t in range(60)]
    slow, fast = Evaluator(), Evaluator()
    ctx = context()
    slow_out = [(o.rule, o.active, o.at_us) for t, c, v in rows
                for o in slow.step(ctx, c, int(t * S), v, int(t * S))]
    fast_out = [(o.rule, o.active, o.at_us) for t, c, v in rows
                for o in fast.step(ctx, c, int(t * S), v, int(t * S / 1000))]
    assert slow_out == fast_out and ("seizure_torque_high", True, 7 * S) in slow_out


def test_late_readings_are_counted_not_evaluated() -> None:
    ev, ctx = Evaluator(), context()
    feed(ev, ctx, [(10, "screw_torque_nm", 1000.0)])
    assert feed(ev, ctx, [(5, "screw_torque_nm", 1999.0)]) == []
    assert ev.late == 1 and ev.last["screw_torque_nm"] == (10 * S, 1000.0)


# ------------------------------------------------------------------------ the model rules


def test_torque_above_and_below_the_provisional_band() -> None:
    """Expected = k × torque/Pa × P = 60 N·m; before anything is learned the band is
    k ÷ 1.7 … k × 1.7: above 102 N·m seizes, below 35.3 N·m (screw running) blows back."""
    ctx = context()
    base = [(0, "reactor_pressure_pa", 2e5), (0, "screw_speed_rad_s", 5.0)]
    inside = feed(calibrated(ctx), ctx, base + [(t, "screw_torque_nm", 95.0) for t in range(12)])
    assert conditions(inside, "seizure_torque_above_model") == []
    high = feed(calibrated(ctx), ctx, base + [(t, "screw_torque_nm", 105.0) for t in range(12)])
    assert conditions(high, "seizure_torque_above_model") == [(10.0, True)]
    low = feed(calibrated(ctx), ctx, base + [(t, "screw_torque_nm", 30.0) for t in range(12)])
    assert conditions(low, "blowback_torque_below_model") == [(10.0, True)]
    assert "(bottom of the provisional band)" in next(
        o.message for o in low if o.rule == "blowback_torque_below_model")
    stopped = feed(calibrated(ctx), ctx, [(0, "reactor_pressure_pa", 2e5),
                                          (0, "screw_speed_rad_s", 0.0)]
                   + [(t, "screw_torque_nm", 30.0) for t in range(12)])
    assert conditions(stopped, "blowback_torque_below_model") == []


def test_without_a_calibration_the_model_rules_cannot_judge() -> None:
    ctx = context()
    out = feed(Evaluator(), ctx, [(0, "reactor_pressure_pa", 2e5), (0, "screw_speed_rad_s", 5.0)]
               + [(t, "screw_torque_nm", 500.0) for t in range(20)])
    assert {o.rule for o in out} == set()


def test_blown_plug_needs_a_torque_dive_with_falling_pressure() -> None:
    ctx = context()
    dive_only = feed(calibrated(ctx), ctx, [(0, "reactor_pressure_pa", 2e5),
                                            (0, "screw_torque_nm", 60.0),
                                            (1, "screw_torque_nm", 20.0)])
    assert conditions(dive_only, "blowback_blown_plug") == []
    blown = feed(calibrated(ctx), ctx, [(0, "reactor_pressure_pa", 2e5),
                                        (0, "screw_torque_nm", 60.0),
                                        (1, "screw_torque_nm", 20.0),
                                        (1.5, "reactor_pressure_pa", 1.5e5)])
    assert conditions(blown, "blowback_blown_plug") == [(1.5, True)]


def test_plug_pressure_uses_the_torque_inferred_peak() -> None:
    """Predicted peak 8.6 × 2e5 = 1.72 MPa < 5 MPa, but torque 3.5 × expected infers 6 MPa."""
    ctx = context()
    out = feed(calibrated(ctx), ctx, [(0, "reactor_pressure_pa", 2e5)]
               + [(t, "screw_torque_nm", 210.0) for t in range(0, 4)])
    assert conditions(out, "seizure_plug_pressure") == [(2.0, True)]


# -------------------------------------------------------------------------- data quality


def test_flatline_suppresses_the_model_rules_and_says_so() -> None:
    ctx = context()
    out = feed(calibrated(ctx), ctx, [(0, "reactor_pressure_pa", 2e5)]
               + [(t, "screw_torque_nm", 60.0) for t in range(0, 40, 5)])
    assert conditions(out, "dq_flatline_screw_torque_nm") == [(30.0, True)]
    suppressed = [o for o in out if o.kind == "suppression" and o.active]
    assert {o.rule for o in suppressed} == set(MODEL_RULES)
    assert all("suppressed by design" in o.message and o.at_us == 30 * S for o in suppressed)


def test_stale_is_judged_by_the_wall_clock_and_stamped_with_its_cause() -> None:
    """Staleness activates at its deadline (arrival + 30 s), the suppressions it causes carry
    the same wall-clock stamp and come after it; a reading that arrives clears it then."""
    ctx, ev = context(), Evaluator()
    feed(ev, ctx, [(0, "screw_torque_nm", 60.0), (0, "reactor_pressure_pa", 2e5)])
    assert ev.check_stale(ctx, 10 * S) == []
    stale = ev.check_stale(ctx, 31 * S + 400_000)
    assert [(o.kind, o.rule) for o in stale] == [
        ("condition", "dq_stale_screw_torque_nm"),
        *[("suppression", rule) for rule in MODEL_RULES],
        ("condition", "dq_stale_reactor_pressure_pa")]
    assert all(o.at_us == 30 * S for o in stale)
    back = ev.step(ctx, "screw_torque_nm", 32 * S, 61.0, wall_us=40 * S)
    assert ("condition", "dq_stale_screw_torque_nm", False, 40 * S) in [
        (o.kind, o.rule, o.active, o.at_us) for o in back]


def test_state_survives_a_round_trip_through_json() -> None:
    ctx = context()
    ev = calibrated(ctx)
    feed(ev, ctx, [(0, "reactor_pressure_pa", 2e5), (1, "screw_torque_nm", 1900.0)])
    again = Evaluator.load(json.loads(json.dumps(ev.dump())),
                           json.loads(json.dumps(ev.dump_learner())))
    assert again.dump() == ev.dump() and again.calibration == ev.calibration
    assert conditions(feed(again, ctx, [(3.5, "screw_torque_nm", 1900.0)]),
                      "seizure_torque_high") == [(3.5, True)]


# ----------------------------------------------------------------------------- lifecycle


def test_lifecycle_paths() -> None:
    """ISA-18.2: normal → unack → ack → normal; unack → rtn-unack → (ack) normal; re-alarm;
    shelving hides and unshelving re-annunciates an active condition."""
    a = lifecycle.Alarm()
    t = lifecycle.on_condition(a, True, 1)
    assert t is not None and (t.event, t.alarm.state) == ("activated", lifecycle.UNACK)
    acked = lifecycle.acknowledge(t.alarm, 2)
    assert acked is not None and acked.alarm.state == lifecycle.ACKED
    assert lifecycle.re_alarm(acked.alarm, 5, 10) is None
    again = lifecycle.re_alarm(acked.alarm, 12, 10)
    assert again is not None and (again.event, again.alarm.state) == ("re_alarm", lifecycle.UNACK)
    rtn = lifecycle.on_condition(t.alarm, False, 3)
    assert rtn is not None and rtn.alarm.state == lifecycle.RTN_UNACK
    ack_rtn = lifecycle.acknowledge(rtn.alarm, 4)
    assert ack_rtn is not None and ack_rtn.alarm.state == lifecycle.NORMAL
    cleared = lifecycle.on_condition(acked.alarm, False, 6)
    assert cleared is not None and (cleared.event, cleared.alarm.state) == ("cleared", "normal")
    shelved = lifecycle.hide(t.alarm, lifecycle.SHELVED)
    assert shelved is not None and shelved.alarm.state == lifecycle.SHELVED
    hidden = lifecycle.on_condition(shelved.alarm, False, 7)
    assert hidden is not None and hidden.event == "condition_changed_hidden"
    assert lifecycle.unhide(hidden.alarm, lifecycle.SHELVED, 8).alarm.state == "normal"  # type: ignore[union-attr]
    back = lifecycle.unhide(shelved.alarm, lifecycle.SHELVED, 8)
    assert back is not None and back.alarm.state == lifecycle.UNACK  # still active
    assert back.alarm.activated_us == 8  # annunciated as a new alarm
    oos = lifecycle.hide(t.alarm, lifecycle.OUT_OF_SERVICE)
    assert oos is not None
    assert lifecycle.hide(oos.alarm, lifecycle.SUPPRESSED) is None  # OOS wins
