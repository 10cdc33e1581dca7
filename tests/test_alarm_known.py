"""What the alarm engine keeps of a feeder between batches (``service.alarms.engine.Known``) is
good exactly while ``rule_state.context_version`` has not moved, on both engines: every writer
of what it keeps moves the stamp (the triggers of migration 0010), in its own transaction only,
and an engine that keeps what it read gives the journal an engine reading everything afresh
for every batch gives, across a feedstock change, learned calibrations, operators'
acknowledgements, a band change and a feedstock's correction."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from datetime import timedelta
from typing import Any

import psycopg
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Connection, Engine, event, select, text
from sqlalchemy.orm import Session
from test_alarm_replay import make_feeder, stream

from adapters.simulator import WETTER_STOVER, Scenario, change_feedstock, ramp
from alarm_fixtures import T0
from core.reading import Reading as RawReading
from service.alarms.engine import AlarmEngine, locked_state
from service.db import make_engine
from service.ingest import Reading
from service.runtime import Runtime, build_runtime
from service.settings import Settings
from service.tables import CalibrationRow, JournalRow, RuleStateRow

S = 1_000_000


# ------------------------------------------------------------------------------ the stamp


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    made = make_engine(db_url)
    yield made
    made.dispose()


def stamps(engine: Engine) -> dict[int, int]:
    with engine.connect() as conn:
        return dict(conn.execute(select(RuleStateRow.feeder_id,
                                        RuleStateRow.context_version)).all())


def test_every_writer_moves_its_feeders_stamp_and_a_rollback_leaves_it(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any],
        engine: Engine) -> None:
    """Each statement below, run on its own, moves the stamp of the feeders whose kept context
    it changes and no other's; the same statement rolled back leaves every stamp as it was."""
    first = int(feeder["id"])
    second = make_feeder(client, admin, feeder, "second", {})
    other = client.post("/v1/feedstocks", headers=admin, json={
        "name": "other", "wall_friction_angle_deg": 25.0, "internal_friction_angle_deg": 45.0})
    assert other.status_code == 201, other.text
    with Session(engine) as session, session.begin():
        for fid in (first, second):
            locked_state(session, fid, 0)
    shared, own = int(feeder["feedstock_id"]), int(other.json()["id"])
    t = 1_700_000_000_000_000
    writes: list[tuple[str, dict[str, Any], set[int]]] = [
        ("INSERT INTO feedstock_assignments (feeder_id, feedstock_id, start_us, note) VALUES "
         "(:f, :s, :t, '')", {"f": first, "s": own, "t": t}, {first}),
        ("UPDATE feedstock_assignments SET note = 'moved' WHERE feeder_id = :f AND "
         "feedstock_id = :s", {"f": first, "s": own}, {first}),
        ("UPDATE feedstocks SET wall_friction_angle_deg = 22.0 WHERE id = :s", {"s": shared},
         {first, second}),  # both feeders have loaded it
        ("UPDATE feedstocks SET wall_friction_angle_deg = 26.0 WHERE id = :s", {"s": own},
         {first}),
        ("INSERT INTO calibrations (feeder_id, k, spread, samples, start_us, end_us, "
         "accepted_by, created_us, kind, effective_us, note) VALUES (:f, 0.3, 0.01, 100, 0, 1, "
         "'test', 1, 'calibration', 1, '')", {"f": second}, {second}),
        ("UPDATE calibrations SET note = 'x' WHERE feeder_id = :f", {"f": second}, {second}),
        ("DELETE FROM calibrations WHERE feeder_id = :f", {"f": second}, {second}),
        ("UPDATE feeders SET max_plug_pressure_pa = 4e6 WHERE id = :f", {"f": second}, {second}),
        ("INSERT INTO alarms (feeder_id, rule, state, active, priority, message, changed_us, "
         "out_of_service, shelve_one_shot, activations) VALUES (:f, 'torque_high', 'normal', "
         "false, 'high', '', 1, false, false, '')", {"f": first}, {first}),
        ("UPDATE alarms SET message = 'm' WHERE feeder_id = :f", {"f": first}, {first}),
        ("DELETE FROM alarms WHERE feeder_id = :f", {"f": first}, {first}),
        ("DELETE FROM feedstock_assignments WHERE feeder_id = :f AND feedstock_id = :s",
         {"f": first, "s": own}, {first}),
    ]
    for sql, params, moved in writes:
        before = stamps(engine)
        with engine.connect() as conn:
            conn.execute(text(sql), params)
            conn.rollback()
        assert stamps(engine) == before, f"rolled back, yet a stamp moved: {sql}"
        with engine.begin() as conn:
            assert conn.execute(text(sql), params).rowcount >= 1, sql
        after = stamps(engine)
        assert {f for f in before if after[f] != before[f]} == moved, sql


# ------------------------------------------------------------------ kept against afresh


class Afresh(AlarmEngine):
    """The engine reading everything again for every batch (what it kept, dropped)."""

    def __call__(self, conn: Connection, readings: Sequence[Reading]) -> None:
        self._kept.clear()
        super().__call__(conn, readings)


def engine_journal(runtime: Runtime, feeder_id: int) -> list[tuple[Any, ...]]:
    """The engine's entries (operators' carry the wall clock) and the operators' events."""
    with Session(runtime.engine) as session:
        rows = session.scalars(select(JournalRow).where(JournalRow.feeder_id == feeder_id)
                               .order_by(JournalRow.id))
        return [(j.rule, j.event, j.state, j.value, j.limit_value, j.message)
                + ((j.event_us,) if j.actor == "engine" else (j.actor,)) for j in rows]


def learned(runtime: Runtime, feeder_id: int) -> list[tuple[Any, ...]]:
    with Session(runtime.engine) as session:
        rows = session.scalars(select(CalibrationRow).where(
            CalibrationRow.feeder_id == feeder_id).order_by(CalibrationRow.id))
        return [(c.kind, c.k, c.spread, c.start_us, c.end_us, c.effective_us, c.mode,
                 c.lower_ratio, c.upper_ratio) for c in rows if c.accepted_by == "engine"
                or c.accepted_by.startswith("auto")]


def test_an_engine_that_keeps_what_it_read_journals_what_one_reading_afresh_does(
        client: TestClient, admin: dict[str, str], operator: dict[str, str],
        feeder: dict[str, Any], settings: Settings) -> None:
    """Two identical feeders, the same stream, the same API changes between the same batches:
    one evaluated by an engine that keeps what it read between batches, the other by one
    reading everything afresh for every batch. Their journals and learned calibrations are
    equal, and the stream raises alarms after the changes (so a kept context gone stale would
    show)."""
    kept_runtime, afresh_runtime = (build_runtime(settings, alarms=False) for _ in range(2))
    kept_runtime.pipeline.hooks.insert(0, AlarmEngine())
    afresh_runtime.pipeline.hooks.insert(0, Afresh())
    try:
        bands = {"auto_calibrate_s": 300}
        kept, afresh = (make_feeder(client, admin, feeder, name, bands)
                        for name in ("kept", "afresh"))
        wetter = client.post("/v1/feedstocks", headers=admin, json={
            "name": "wetter stover",
            "wall_friction_angle_deg": WETTER_STOVER.wall_friction_angle_deg,
            "internal_friction_angle_deg": WETTER_STOVER.internal_friction_angle_deg})
        assert wetter.status_code == 201, wetter.text
        plan = Scenario("known", "a feedstock change, then a starved feed", (
            change_feedstock(1470.0, WETTER_STOVER, over_s=60.0),
            ramp(2400.0, "starvation", 0.3, over_s=120.0)))
        readings = {fid: stream(fid, plan, 3600.0) for fid in (kept, afresh)}

        def post(until_s: float) -> None:
            for fid, runtime in ((kept, kept_runtime), (afresh, afresh_runtime)):
                due = [r for r in readings[fid] if r.time < T0 + timedelta(seconds=until_s)]
                readings[fid] = readings[fid][len(due):]
                for i in range(0, len(due), 600):
                    runtime.pipeline.ingest(due[i:i + 600])

        def both(change: Callable[[int], None]) -> None:
            for fid in (kept, afresh):
                change(fid)

        post(1200.0)
        both(lambda fid: check(client.post(f"/v1/feeders/{fid}/feedstock", headers=admin, json={
            "feedstock_id": wetter.json()["id"],
            "at": (T0 + timedelta(seconds=1500.0)).isoformat()})))
        post(2700.0)
        raised = [(rule, state) for rule, event, state, *_ in engine_journal(kept_runtime, kept)
                  if event == "activated"]
        assert raised, "the starved feed raised nothing: the comparison would prove little"
        for rule, _ in raised:
            both(lambda fid, rule=rule: client.post(  # type: ignore[misc]
                f"/v1/alarms/{fid}/{rule}/acknowledge", headers=operator, json={}))
        both(lambda fid: check(client.patch(f"/v1/feeders/{fid}", headers=admin, json={
            "bands": {**bands, "rules": {"blowback_torque_below_model": {"limit": 0.2}}}})))
        post(3000.0)
        check(client.patch(f"/v1/feedstocks/{wetter.json()['id']}", headers=admin,
                           json={"wall_friction_angle_deg": 24.0}))
        post(3600.0)
        assert engine_journal(kept_runtime, kept) == engine_journal(afresh_runtime, afresh)
        assert learned(kept_runtime, kept) == learned(afresh_runtime, afresh)
        assert len(learned(kept_runtime, kept)) >= 1
    finally:
        kept_runtime.close()
        afresh_runtime.close()


def check(response: Any) -> None:
    assert response.status_code < 300, response.text


@pytest.mark.parametrize("migrated_url", ["postgresql"], indirect=True)
def test_an_assignment_and_its_feedstocks_update_at_once_move_the_stamp_after_both(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any],
        engine: Engine) -> None:
    """PostgreSQL only (SQLite has one writer): a feedstock assigned in one transaction and
    corrected in another, both in flight at once. Without the assignment's trigger taking the
    feedstock FOR SHARE, the update saw no feeder loading it and moved no stamp, so a batch
    between the two commits kept the feedstock as it was before the correction. Now the update
    waits for the assignment, and the stamp moves again once the correction commits."""
    fid = int(feeder["id"])
    other = client.post("/v1/feedstocks", headers=admin, json={
        "name": "other", "wall_friction_angle_deg": 25.0, "internal_friction_angle_deg": 45.0})
    assert other.status_code == 201, other.text
    stock = int(other.json()["id"])
    with Session(engine) as session, session.begin():
        locked_state(session, fid, 0)
    dsn = engine.url.set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(dsn) as assigning, psycopg.connect(dsn) as correcting:
        assigning.execute("INSERT INTO feedstock_assignments (feeder_id, feedstock_id, "
                          "start_us, note) VALUES (%s, %s, 1, '')", (fid, stock))
        correction = threading.Thread(target=lambda: correcting.execute(
            "UPDATE feedstocks SET wall_friction_angle_deg = 30 WHERE id = %s", (stock,)))
        correction.start()
        correction.join(0.5)
        assert correction.is_alive(), "the correction did not wait for the assignment"
        assigning.commit()
        after_assignment = stamps(engine)[fid]
        correction.join(10)
        assert not correction.is_alive()
        correcting.commit()
    assert stamps(engine)[fid] != after_assignment


@pytest.mark.parametrize("migrated_url", ["postgresql"], indirect=True)
def test_a_rule_state_lock_that_times_out_costs_no_reading(
        client: TestClient, ingester: dict[str, str], feeder: dict[str, Any],
        settings: Settings, engine: Engine) -> None:
    """PostgreSQL aborts a transaction at its first failed statement: the engine's savepoint
    opens before the rule-state lock, so a lock that times out (the state held elsewhere, the
    pipeline's connections with a 300 ms lock_timeout) rolls back the alarm work only, and
    the batch's readings are stored and acknowledged."""
    fid = int(feeder["id"])
    runtime = build_runtime(settings)
    event.listen(runtime.engine, "connect", lambda dbapi, _record: (
        dbapi.execute("SET lock_timeout = '300ms'"), dbapi.commit()))
    runtime.engine.dispose()  # connections made before the listener go
    holder_dsn = engine.url.set(drivername="postgresql").render_as_string(hide_password=False)
    with Session(engine) as session, session.begin():
        locked_state(session, fid, 0)
    batch = [RawReading(fid, T0 + timedelta(seconds=i), "reactor_pressure_pa", 2e5 + i, "http")
             for i in range(20)]
    try:
        with psycopg.connect(holder_dsn) as holder:
            holder.execute("SELECT 1 FROM rule_state WHERE feeder_id = %s FOR UPDATE", (fid,))
            result = runtime.pipeline.ingest(batch)
            holder.rollback()
    finally:
        runtime.close()
    assert result.stored == 20
    with engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM readings WHERE feeder_id = :f"),
                            {"f": fid}).scalar_one() == 20
