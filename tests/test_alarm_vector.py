"""The vectorised evaluation of a batch (service/alarms/vector.py) against the reference, the
per-reading :meth:`Evaluator.step`: random batches (shuffled within equal times, late readings,
re-sent keys, on/off delays, deadbands, flat-lines, stale channels, stopped screws, a feedstock
change and a calibration in mid-batch) give the same outcomes (every alarm transition, its time
and value), the same things learned and the same rule state from both paths; and through the
real engine on a real database, the same journal."""

from __future__ import annotations

import random
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import select
from sqlalchemy.orm import Session

from adapters.simulator import PlantConfig, simulate
from alarm_fixtures import T0
from core.channels import BY_CODE, BY_NAME
from core.clock import from_us, to_us
from core.reading import Reading as PipelineReading
from service.alarms.engine import AlarmEngine
from service.alarms.evaluator import Calibration, Evaluator
from service.alarms.rules import RULESET, FeederContext
from service.alarms.vector import FeederBatch, by_feeder, evaluate_batch, fast_forward
from service.demo import seed_demo
from service.ingest import BatchArrays, Reading, batch_arrays
from service.runtime import Runtime, build_runtime
from service.settings import Settings
from service.tables import JournalRow, RuleStateRow

S = 1_000_000
TORQUE_PER_PA = 4.0e-3
"""Model torque per pascal of the made-up feedstock [N·m/Pa]"""
K = 0.3
P = 2.5e5
NOMINAL = {"screw_torque_nm": K * TORQUE_PER_PA * P, "reactor_pressure_pa": P,
           "screw_speed_rad_s": 5.0, "plug_pressure_pa": 2.0e6, "motor_current_a": 60.0,
           "motor_torque_pct": 40.0}
LEVELS = (1.0, 1.0, 1.0, 1.0, 1.001, 0.999, 0.0, 0.3, 0.6, 1.3, 1.6, 2.2, 3.0)
"""Multiples of the nominal value a reading takes: mostly healthy, some far out"""
CHANNEL_WEIGHTS = ("screw_torque_nm",) * 4 + ("reactor_pressure_pa",) * 4 + (
    "screw_speed_rad_s",) * 2 + ("plug_pressure_pa", "motor_current_a")


def context(rules: dict[str, Any], feedstock_since_us: int | None = None,
            torque_per_pa: float | None = TORQUE_PER_PA, auto: float | None = None,
            max_plug_pa: float | None = 5.0e6, peak_ratio: float | None = 9.0) -> FeederContext:
    return FeederContext(2185.0, 6.0, max_plug_pa, torque_per_pa, peak_ratio, RULESET.configs(
        {"rules": rules}), feedstock_since_us=feedstock_since_us, auto_calibrate_s=auto,
        ruleset=RULESET)


overrides = st.dictionaries(
    st.sampled_from(sorted(RULESET.judges)),
    st.fixed_dictionaries({}, optional={
        "on_delay_s": st.sampled_from([0.0, 0.5, 2.0, 5.0]),
        "off_delay_s": st.sampled_from([0.0, 1.0, 5.0]),
        "deadband": st.sampled_from([0.0, 0.02, 0.2]),
        "limit": st.sampled_from([0.5, 0.8, 2.0, 3.0])}),
    max_size=4)


@st.composite
def streams(draw: st.DrawFn) -> dict[str, Any]:
    """Batches of readings for one feeder, with the context they are judged in."""
    rng = random.Random(draw(st.integers(0, 2**32)))
    rules = draw(overrides)
    for flat in ("dq_flatline_screw_torque_nm", "dq_flatline_reactor_pressure_pa"):
        if draw(st.booleans()):
            rules[flat] = {"limit": draw(st.sampled_from([1.0, 3.0, 30.0]))}
    batches: list[list[Reading]] = []
    t = 10 * S
    excursion = draw(st.floats(0.0, 0.3))
    hold = draw(st.floats(0.0, 0.9))
    last: dict[str, float] = {}
    for _ in range(draw(st.integers(1, 5))):
        if batches and rng.random() < 0.3:
            t -= rng.randint(0, 20) * S  # a late batch
        rows = []
        for _ in range(draw(st.integers(1, 300))):
            t += rng.choice((0, 0, 1, 10, 100, 500, 1000, 250_000, 2 * S))
            channel = rng.choice(CHANNEL_WEIGHTS)
            if channel in last and rng.random() < hold:
                value = last[channel]  # flat
            else:
                level = rng.choice(LEVELS) if rng.random() < excursion else 1.0
                value = NOMINAL[channel] * level * (1 + rng.uniform(-0.01, 0.01))
            last[channel] = value
            rows.append(Reading(1, BY_NAME[channel].code, t, value, 0))
        if rows and rng.random() < 0.2:
            rows.append(rng.choice(rows))  # a re-sent reading
        rng.shuffle(rows)
        batches.append(rows)
    return {"rules": rules, "batches": batches, "seed": rng.random(),
            "calibrated": draw(st.booleans()), "auto": draw(st.sampled_from([None, 20.0])),
            "split": draw(st.booleans()), "stale_s": draw(st.sampled_from([None, 1.0, 40.0])),
            "model": draw(st.sampled_from([{}, {"max_plug_pa": None}, {"peak_ratio": None},
                                           {"torque_per_pa": None}]))}


def run(case: dict[str, Any], vectorised: bool) -> tuple[list[Any], dict[str, Any],
                                                          dict[str, Any]]:
    """Every batch through :func:`evaluate_batch` (and the wall-clock staleness check between
    batches): what came out, in order, and the final state."""
    ev = Evaluator()
    if case["calibrated"]:
        ev.calibration = Calibration(K, 0.02, 10, 0)
    ctx = context(case["rules"], auto=case["auto"], **case.get("model", {}))
    out: list[Any] = []
    wall = 100 * S
    for rows in case["batches"]:
        ordered = sorted(rows, key=lambda r: r.ts_us)
        timeline = [(ordered[0].ts_us, ctx)]
        calibrations: list[Calibration] = []
        if case["split"] and len(ordered) > 2:
            middle = ordered[len(ordered) // 2].ts_us
            timeline.append((middle, replace(ctx, torque_per_pa=None if ctx.torque_per_pa is None
                                             else TORQUE_PER_PA * 1.2,
                                             feedstock_since_us=middle)))
            calibrations.append(Calibration(K * 1.2, 0.03, 8, middle + 1))
        batch = by_feeder(rows)[1]

        evaluate_batch(ev, timeline, calibrations, batch, wall, out.append, out.append,
                       vectorised=vectorised)
        wall += 2 * S
        if case["stale_s"] is not None:
            wall += int(case["stale_s"] * S)
            out += ev.check_stale(ctx, wall)
    return out, ev.dump(), ev.dump_learner()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams())
def test_vectorised_equals_per_reading(case: dict[str, Any]) -> None:
    reference = run(case, vectorised=False)
    fast = run(case, vectorised=True)
    assert fast[0] == reference[0]
    assert fast[1] == reference[1]
    assert fast[2] == reference[2]


def test_a_healthy_batch_is_taken_at_once() -> None:
    """A long healthy batch (the common case): :func:`fast_forward` takes all of it in one go,
    and leaves the state stepping it reading by reading leaves."""
    rows = [Reading(1, BY_NAME[c].code, 10 * S + i * 1000, NOMINAL[c] * (1 + 1e-4 * (i % 7)), 0)
            for i, c in enumerate(CHANNEL_WEIGHTS * 400)]
    ctx = context({})
    fast, reference = Evaluator(), Evaluator()
    for ev in (fast, reference):
        ev.calibration = Calibration(K, 0.02, 10, 0)
    batch = by_feeder(rows)[1]
    assert fast_forward(fast, ctx, batch.columns, 0, len(rows), 7) == len(rows)
    outcomes = [o for r in rows for o in reference.step(ctx, BY_CODE[r.channel].name, r.ts_us,
                                                          r.value, 7)]
    assert outcomes == []
    assert fast.dump() == reference.dump()
    assert fast.windows["screw_torque_nm"] == reference.windows["screw_torque_nm"]


# ------------------------------------------------------------- through the real engine


@pytest.fixture
def two_engines(settings: Settings) -> Iterator[tuple[Runtime, Runtime]]:
    """Two runtimes on one database: one's alarm engine vectorised, the other's not."""
    fast, reference = (build_runtime(settings, alarms=False) for _ in range(2))
    fast.pipeline.hooks.append(AlarmEngine(lambda: 5 * S))
    reference.pipeline.hooks.append(AlarmEngine(lambda: 5 * S, vectorised=False))
    yield fast, reference
    fast.close()
    reference.close()


def journal(runtime: Runtime, feeder_id: int) -> list[tuple[Any, ...]]:
    with Session(runtime.engine) as session:
        rows = session.scalars(select(JournalRow).where(JournalRow.feeder_id == feeder_id)
                               .order_by(JournalRow.id))
        return [(j.rule, j.event, j.state, j.event_us, j.value, j.limit_value, j.message)
                for j in rows]


def rule_state(runtime: Runtime, feeder_id: int) -> Any:
    with Session(runtime.engine) as session:
        row = session.get(RuleStateRow, feeder_id)
        assert row is not None
        state = dict(row.state)
        state.pop("calibration")  # holds its own row id
        return state


@pytest.mark.parametrize("scenario", ["densification_seizure", "blown_plug", "starved_feed"])
def test_engine_journal_is_the_same(client: TestClient, admin: dict[str, str],
                                    feeder: dict[str, Any], two_engines: tuple[Runtime, Runtime],
                                    scenario: str) -> None:
    fast, reference = two_engines
    body = {k: feeder[k] for k in ("geometry", "drive", "feedstock_id", "max_plug_pressure_pa")}
    ids = []
    for name in ("fast", "reference"):
        made = client.post("/v1/feeders", headers=admin, json={
            **body, "name": f"{scenario} {name}", "bands": {"auto_calibrate_s": 60}})
        assert made.status_code == 201, made.text
        ids.append(int(made.json()["id"]))
    for runtime, fid in zip((fast, reference), ids, strict=True):
        config = PlantConfig(feeder_id=fid, sample_rate_hz=10.0, seed=5,
                             channels=("screw_torque_nm", "reactor_pressure_pa",
                                       "screw_speed_rad_s"))
        readings = list(simulate(config, scenario, 400.0, T0))
        for i in range(0, len(readings), 1000):
            runtime.pipeline.ingest(readings[i:i + 1000])
    assert journal(fast, ids[0]) == journal(reference, ids[1])
    assert len(journal(reference, ids[1])) > 0
    assert rule_state(fast, ids[0]) == rule_state(reference, ids[1])


# ------------------------------------------------------- one set of arrays for every hook


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([4, 1, 7]), st.sampled_from(sorted(BY_CODE)),
                          st.integers(0, 50), st.floats(-1e3, 1e3)), min_size=1, max_size=60))
def test_a_batch_of_several_feeders_splits_as_each_feeder_alone(
        rows: list[tuple[int, int, int, float]]) -> None:
    """Split from the whole batch's arrays, each feeder gets what its readings alone give:
    the same readings in time order (equal times in batch order), the same columns."""
    readings = [Reading(f, c, t * S, v, 0) for f, c, t, v in rows]
    split = by_feeder(readings, BatchArrays.of(readings))
    firsts = list(dict.fromkeys(r.feeder_id for r in readings))
    assert list(split) == firsts
    for feeder, batch in split.items():
        alone = FeederBatch([r for r in readings if r.feeder_id == feeder])
        assert batch.readings == alone.readings == sorted(alone.readings, key=lambda r: r.ts_us)
        assert batch.ts == alone.ts
        for name in ("ts", "value", "code"):
            got, want = getattr(batch.columns, name), getattr(alone.columns, name)
            assert got.dtype == want.dtype and got.tolist() == want.tolist()


def test_the_hooks_of_a_batch_share_one_set_of_arrays(db_url: str, tmp_path: Any) -> None:
    """Made once, by the first hook asking, for the readings the hooks are handed; other
    readings get arrays of their own; none is kept after the batch."""
    runtime = build_runtime(Settings(database_url=db_url, data_dir=tmp_path))
    seen: list[tuple[object, BatchArrays, BatchArrays]] = []

    def hook(conn: Any, readings: Any) -> None:
        other = list(readings)
        seen.append((readings, batch_arrays(conn, readings), batch_arrays(conn, other)))

    runtime.pipeline.hooks[:0] = [hook]
    runtime.pipeline.hooks.append(hook)
    seed_demo(runtime)
    start = to_us(T0) + 3_600 * S
    runtime.pipeline.ingest([PipelineReading(1, from_us(start + i * 100_000),
                                             "screw_torque_nm", 300.0 + i, "http")
                             for i in range(50)])
    runtime.close()
    (first, a1, o1), (second, a2, o2) = seen
    assert first is second and a1 is a2  # the alarm engine and the rollups between them too
    assert o1 is not a1 and o2 is not o1 and o1.ts_us.tolist() == a1.ts_us.tolist()
    assert a1.value.tolist() == [300.0 + i for i in range(50)]
