"""The alarm rules and the ISA-18.2 lifecycle, without a database (pure functions)."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from service.alarms import lifecycle
from service.alarms.rules import (
    DEFAULT_RULES,
    Evaluator,
    FeederContext,
    Outcome,
    rule_configs,
)

RATED_NM = 2000.0
S = 1_000_000  # one second [µs]


def context(k: float | None = 0.25, spread: float | None = 0.02,
            overrides: dict[str, object] | None = None) -> FeederContext:
    return FeederContext(rated_torque_nm=RATED_NM, rated_speed_rad_s=6.0,
                         max_plug_pressure_pa=5e6, torque_per_pa=1.2e-3, peak_ratio=8.6,
                         k=k, spread=spread, rules=rule_configs(overrides))


def feed(ev: Evaluator, ctx: FeederContext,
         rows: Sequence[tuple[float, str, float]]) -> list[Outcome]:
    out: list[Outcome] = []
    for t_s, channel, value in rows:
        out += ev.step(ctx, channel, int(t_s * S), value, wall_us=int(t_s * S))
    return out


def conditions(outcomes: list[Outcome], rule: str) -> list[tuple[float, bool]]:
    return [(o.at_us / S, o.active) for o in outcomes if o.rule == rule and o.kind == "condition"]


def test_torque_high_obeys_on_delay_off_delay_and_deadband() -> None:
    """Limit 0.8 × 2000 = 1600 N·m; on-delay 2 s, off-delay 5 s, deadband 5 % (clear < 1520)."""
    ev, ctx = Evaluator(), context(k=None)
    rows: list[tuple[float, str, float]] = [(0, "reactor_pressure_pa", 2e5)]
    rows += [(t, "screw_torque_nm", 1700.0) for t in (1.0, 2.0, 2.9)]   # 1.9 s: not yet
    rows += [(t, "screw_torque_nm", 1500.0) for t in (3.0,)]          # a dip resets the delay
    rows += [(t, "screw_torque_nm", 1700.0) for t in (4.0, 5.0, 6.0)]  # ≥ 2 s: activates at 6
    rows += [(t, "screw_torque_nm", 1580.0) for t in (7.0, 20.0)]      # inside deadband: stays
    rows += [(t, "screw_torque_nm", 1500.0) for t in (21.0, 25.0, 26.0)]  # clears 5 s later
    assert conditions(feed(ev, ctx, rows), "seizure_torque_high") == [(6.0, True), (26.0, False)]


def test_rules_run_in_event_time_whatever_the_arrival_speed() -> None:
    """The same readings fed with wall clocks 1000× faster give the same transitions."""
    rows = [(t * 0.5, "screw_torque_nm", 1900.0 if 10 <= t < 30 else 1000.0) for t in range(60)]
    slow, fast = Evaluator(), Evaluator()
    ctx = context(k=None)
    slow_out = [(o.rule, o.active, o.at_us) for t, c, v in rows
                for o in slow.step(ctx, c, int(t * S), v, int(t * S))]
    fast_out = [(o.rule, o.active, o.at_us) for t, c, v in rows
                for o in fast.step(ctx, c, int(t * S), v, int(t * S / 1000))]
    assert slow_out == fast_out and ("seizure_torque_high", True, 7 * S) in slow_out


def test_late_readings_are_counted_not_evaluated() -> None:
    ev, ctx = Evaluator(), context(k=None)
    feed(ev, ctx, [(10, "screw_torque_nm", 1000.0)])
    assert feed(ev, ctx, [(5, "screw_torque_nm", 1999.0)]) == []
    assert ev.late == 1 and ev.last["screw_torque_nm"] == (10 * S, 1000.0)


def test_torque_above_and_below_the_calibrated_band() -> None:
    """Expected = k × torque/Pa × P = 0.25 × 1.2e-3 × 2e5 = 60 N·m; half band = max(3 × 0.02,
    0.15) = 15 %: above 69 N·m seizes, below 51 N·m (screw running) blows back."""
    ctx = context()
    ev = Evaluator()
    base = [(0, "reactor_pressure_pa", 2e5), (0, "screw_speed_rad_s", 5.0)]
    high = feed(ev, ctx, base + [(t, "screw_torque_nm", 75.0) for t in range(0, 12)])
    assert conditions(high, "seizure_torque_above_model") == [(10.0, True)]
    ev2 = Evaluator()
    low = feed(ev2, ctx, base + [(t, "screw_torque_nm", 40.0) for t in range(0, 12)])
    assert conditions(low, "blowback_torque_below_model") == [(10.0, True)]
    ev3 = Evaluator()
    stopped = feed(ev3, ctx, [(0, "reactor_pressure_pa", 2e5), (0, "screw_speed_rad_s", 0.0)]
                   + [(t, "screw_torque_nm", 40.0) for t in range(0, 12)])
    assert conditions(stopped, "blowback_torque_below_model") == []


def test_blown_plug_needs_a_torque_dive_with_falling_pressure() -> None:
    ctx = context()
    dive_only = feed(Evaluator(), ctx, [(0, "reactor_pressure_pa", 2e5),
                                        (0, "screw_torque_nm", 60.0),
                                        (1, "screw_torque_nm", 20.0)])
    assert conditions(dive_only, "blowback_blown_plug") == []
    blown = feed(Evaluator(), ctx, [(0, "reactor_pressure_pa", 2e5), (0, "screw_torque_nm", 60.0),
                                    (1, "screw_torque_nm", 20.0),
                                    (1.5, "reactor_pressure_pa", 1.5e5)])
    assert conditions(blown, "blowback_blown_plug") == [(1.5, True)]


def test_plug_pressure_uses_the_torque_inferred_peak() -> None:
    """Predicted peak 8.6 × 2e5 = 1.72 MPa < 5 MPa, but torque 3.5 × expected infers 6 MPa."""
    out = feed(Evaluator(), context(), [(0, "reactor_pressure_pa", 2e5)]
               + [(t, "screw_torque_nm", 210.0) for t in range(0, 4)])
    assert conditions(out, "seizure_plug_pressure") == [(2.0, True)]


def test_flatline_suppresses_the_model_rules_and_says_so() -> None:
    ctx = context()
    out = feed(Evaluator(), ctx, [(0, "reactor_pressure_pa", 2e5)]
               + [(t, "screw_torque_nm", 60.0) for t in range(0, 40, 5)])
    assert conditions(out, "dq_flatline_screw_torque_nm") == [(30.0, True)]
    suppressed = [o for o in out if o.kind == "suppression" and o.active]
    assert {o.rule for o in suppressed} == {"seizure_plug_pressure", "seizure_torque_above_model",
                                            "blowback_plug_loose", "blowback_torque_below_model"}
    assert all("suppressed by design" in o.message for o in suppressed)


def test_stale_is_judged_by_the_wall_clock() -> None:
    ctx, ev = context(), Evaluator()
    feed(ev, ctx, [(0, "screw_torque_nm", 60.0), (0, "reactor_pressure_pa", 2e5)])
    assert ev.check_stale(ctx, 10 * S) == []
    stale = ev.check_stale(ctx, 31 * S)
    assert {o.rule for o in stale if o.kind == "condition"} == {
        "dq_stale_screw_torque_nm", "dq_stale_reactor_pressure_pa"}


def test_state_survives_a_round_trip_through_json() -> None:
    import json

    ctx, ev = context(), Evaluator()
    feed(ev, ctx, [(0, "reactor_pressure_pa", 2e5), (1, "screw_torque_nm", 1900.0)])
    again = Evaluator.load(json.loads(json.dumps(ev.dump())))
    assert again.dump() == ev.dump()
    assert conditions(feed(again, ctx, [(3.5, "screw_torque_nm", 1900.0)]),
                      "seizure_torque_high") == [(3.5, True)]


def test_overrides_change_one_field_of_one_rule() -> None:
    rules = rule_configs({"rules": {"seizure_torque_high": {"limit": 0.7, "on_delay_s": 0}}})
    assert rules["seizure_torque_high"].limit == 0.7
    assert rules["seizure_torque_high"].priority == DEFAULT_RULES["seizure_torque_high"].priority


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
    back = lifecycle.unhide(shelved.alarm, lifecycle.SHELVED, 8)
    assert back is not None and back.alarm.state == lifecycle.UNACK  # still active
    oos = lifecycle.hide(t.alarm, lifecycle.OUT_OF_SERVICE)
    assert oos is not None
    assert lifecycle.hide(oos.alarm, lifecycle.SUPPRESSED) is None  # OOS wins


@pytest.mark.parametrize("rule", sorted(DEFAULT_RULES))
def test_every_rule_has_a_known_priority_and_category(rule: str) -> None:
    config = DEFAULT_RULES[rule]
    assert config.priority in ("critical", "high", "medium", "low")
    assert config.category in ("seizure", "blowback", "data_quality")
