"""Replay equals live, on both engines, through the real ingest pipeline and alarm engine: the
same recorded stream posted at full speed and paced in real time, or in any batch size, gives
the same journal, calibration and band history; wall-clock entries carry the clock of their
cause, in causal order."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from datetime import datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from adapters.simulator import (
    WETTER_STOVER,
    PlantConfig,
    Scenario,
    change_feedstock,
    on_wandering_baseline,
    ramp,
    simulate,
)
from alarm_fixtures import T0
from core.clock import now_us, to_us
from core.reading import Reading
from service.alarms.engine import AlarmEngine
from service.runtime import Runtime, build_runtime
from service.settings import Settings
from service.tables import CalibrationRow, JournalRow

CHANNELS = ("screw_torque_nm", "reactor_pressure_pa", "screw_speed_rad_s")
S = 1_000_000


class Clock:
    """A wall clock the test moves (the engine's ``clock``)."""

    def __init__(self, us: int) -> None:
        self.us = us

    def __call__(self) -> int:
        return self.us


@pytest.fixture
def engine_with_clock(settings: Settings) -> Iterator[tuple[Runtime, Clock]]:
    """A runtime whose alarm engine reads a wall clock the test sets: pacing in real time is
    the engine seeing each reading arrive when it was measured, with the wall-clock tick
    running every second between batches."""
    runtime = build_runtime(settings, alarms=False)
    clock = Clock(now_us())
    runtime.pipeline.hooks.append(AlarmEngine(clock))
    yield runtime, clock
    runtime.close()


def make_feeder(client: TestClient, admin: dict[str, str], feeder: dict[str, Any], name: str,
                bands: dict[str, Any]) -> int:
    body = {k: feeder[k] for k in ("geometry", "drive", "feedstock_id", "max_plug_pressure_pa")}
    made = client.post("/v1/feeders", headers=admin, json={**body, "name": name,
                                                           "bands": bands})
    assert made.status_code == 201, made.text
    return int(made.json()["id"])


def stream(feeder_id: int, scenario: Scenario | str, duration_s: float) -> list[Reading]:
    config = PlantConfig(feeder_id=feeder_id, sample_rate_hz=1.0, channels=CHANNELS, seed=3)
    return list(simulate(config, scenario, duration_s, T0))


def journal(runtime: Runtime, feeder_id: int) -> list[tuple[Any, ...]]:
    with Session(runtime.engine) as session:
        rows = session.scalars(select(JournalRow).where(JournalRow.feeder_id == feeder_id)
                               .order_by(JournalRow.id))
        return [(j.rule, j.event, j.state, j.event_us, j.value, j.limit_value, j.message)
                for j in rows]


def learned(runtime: Runtime, feeder_id: int) -> list[tuple[Any, ...]]:
    with Session(runtime.engine) as session:
        rows = session.scalars(select(CalibrationRow).where(
            CalibrationRow.feeder_id == feeder_id).order_by(CalibrationRow.id))
        return [(c.kind, c.k, c.spread, c.start_us, c.end_us, c.effective_us, c.mode,
                 c.lower_ratio, c.upper_ratio) for c in rows]


def post_paced(runtime: Runtime, clock: Clock, readings: Sequence[Reading]) -> None:
    """Live: each second's readings arrive as one batch 0.2 s after they were measured, and
    the wall-clock tick runs after every batch."""
    by_second: dict[datetime, list[Reading]] = {}
    for r in readings:
        by_second.setdefault(r.time, []).append(r)
    for moment, batch in by_second.items():
        clock.us = to_us(moment) + 200_000
        runtime.pipeline.ingest(batch)
        clock.us += 300_000
        with runtime.sessions() as session, session.begin():
            alarms = next(h for h in runtime.pipeline.hooks if isinstance(h, AlarmEngine))
            alarms.tick(session, clock.us)


def post_in_batches(runtime: Runtime, readings: Sequence[Reading], size: int) -> None:
    for i in range(0, len(readings), size):
        runtime.pipeline.ingest(readings[i:i + size])


def test_full_speed_and_real_time_give_the_same_journal(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any],
        engine_with_clock: tuple[Runtime, Clock]) -> None:
    """A starved feed from a wandering baseline, the feeder calibrating itself in event time:
    calibration, band, alarms (rules, transitions, event times, values) all the same."""
    runtime, clock = engine_with_clock
    bands = {"auto_calibrate_s": 120}
    live, replay = (make_feeder(client, admin, feeder, name, bands) for name in ("live", "rp"))
    plan = on_wandering_baseline("starved_feed", 400.0)
    post_paced(runtime, clock, stream(live, plan, 700.0))
    clock.us = now_us()
    post_in_batches(runtime, stream(replay, plan, 700.0), 5000)
    paced, fast = journal(runtime, live), journal(runtime, replay)
    assert paced == fast
    assert {"blowback_torque_below_model", "blowback_plug_loose"} <= {
        rule for rule, event, *_ in paced if event == "activated"}
    assert learned(runtime, live) == learned(runtime, replay)
    kinds = [row[0] for row in learned(runtime, live)]
    assert kinds[0] == "calibration" and "band" in kinds
    _, _, _, start_us, end_us, effective_us, *_ = learned(runtime, live)[0]
    assert end_us - start_us == 120 * S and to_us(T0) <= end_us < to_us(T0) + 130 * S
    assert effective_us == end_us  # held from the reading that completed the window


def test_the_batch_size_does_not_change_the_journal_across_a_feedstock_change(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any],
        engine_with_clock: tuple[Runtime, Clock]) -> None:
    """A feedstock change recorded through the API falls inside a batch: every reading is
    judged by the feedstock holding at its own time, so batches of 700, 2,500 and 3,000 give
    the same journal, and nothing fires before the change."""
    runtime, _ = engine_with_clock
    wetter = client.post("/v1/feedstocks", headers=admin, json={
        "name": "wetter stover", "wall_friction_angle_deg": WETTER_STOVER.wall_friction_angle_deg,
        "internal_friction_angle_deg": WETTER_STOVER.internal_friction_angle_deg})
    assert wetter.status_code == 201, wetter.text
    change_s, duration_s = 1500.0, 3000.0
    plan = Scenario("change", "a recorded feedstock change, then a starved feed", (
        change_feedstock(change_s - 30.0, WETTER_STOVER, over_s=60.0),
        ramp(2400.0, "starvation", 0.3, over_s=120.0)))
    feeders = [make_feeder(client, admin, feeder, f"batch {size}", {"auto_calibrate_s": 300})
               for size in (700, 2500, 3000)]
    for fid in feeders:
        moved = client.post(f"/v1/feeders/{fid}/feedstock", headers=admin, json={
            "feedstock_id": wetter.json()["id"],
            "at": (T0 + timedelta(seconds=change_s)).isoformat()})
        assert moved.status_code == 201, moved.text
    for fid, size in zip(feeders, (700, 2500, 3000), strict=True):
        post_in_batches(runtime, stream(fid, plan, duration_s), size)
    journals = [journal(runtime, fid) for fid in feeders]
    assert journals[0] == journals[1] == journals[2]
    activations = [(rule, at) for rule, event, _, at, *_ in journals[0] if event == "activated"]
    assert activations and all(at > to_us(T0) + 2400 * S for _, at in activations)
    assert learned(runtime, feeders[0]) == learned(runtime, feeders[2])


def test_wall_clock_entries_carry_the_clock_of_their_cause_in_causal_order(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any],
        engine_with_clock: tuple[Runtime, Clock]) -> None:
    """Readings stop: staleness is stamped at its deadline (last arrival + 30 s, wall clock),
    the model rules it suppresses with the same stamp, after it; a reading arriving clears it
    at its arrival, and the unsuppressions follow."""
    runtime, clock = engine_with_clock
    fid = make_feeder(client, admin, feeder, "stale", {"auto_calibrate_s": 120})
    readings = stream(fid, "steady", 180.0)
    post_paced(runtime, clock, readings)
    last_arrival = clock.us - 300_000
    clock.us = last_arrival + 45 * S
    with runtime.sessions() as session, session.begin():
        AlarmEngine(clock).tick(session, clock.us)
    tail = [row for row in journal(runtime, fid) if row[3] >= last_arrival]
    stale = [row for row in tail if row[0].startswith("dq_stale")]
    assert {row[0] for row in stale} == {"dq_stale_screw_torque_nm",
                                         "dq_stale_reactor_pressure_pa"}
    assert {row[3] for row in stale} == {last_arrival + 30 * S}
    suppressed = [i for i, row in enumerate(tail) if row[1] == "suppressed"]
    first_stale = min(i for i, row in enumerate(tail) if row[0].startswith("dq_stale"))
    assert suppressed and min(suppressed) > first_stale
    assert {tail[i][3] for i in suppressed} == {last_arrival + 30 * S}
    clock.us = last_arrival + 60 * S
    late = readings[-1]
    runtime.pipeline.ingest([Reading(fid, late.time + timedelta(seconds=50), "screw_torque_nm",
                                     late.value, "simulator")])
    after = [row for row in journal(runtime, fid) if row[3] >= clock.us]
    assert ("dq_stale_screw_torque_nm", "returned_to_normal") in [(r[0], r[1]) for r in after]
