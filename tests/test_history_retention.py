"""Retention per level on both engines: bounded steps, horizons, rollups kept where raw goes,
the alarm journal and calibrations untouched; PostgreSQL's partitions and default partition."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest
from sqlalchemy import event, text

from history_fixtures import (
    BASE_US,
    HOUR_US,
    TORQUE,
    answers,
    assert_same_buckets,
    history,  # noqa: F401 - the fixture
    ingest,
)
from service.background import Background
from service.db import make_engine, write_gate
from service.history import retention
from service.history.levels import DAY_US, LEVEL_NAMES
from service.history.partitions import ensure_partitions, is_partitioned, partitions
from service.runtime import Runtime

KEEP_RAW_2_DAYS = {name: 0.0 for name in LEVEL_NAMES} | {"raw": 2.0}
NOW_US = BASE_US + 5 * DAY_US + 7 * HOUR_US
"""'Now' for these tests: five days and a bit after the history starts"""


def count(runtime: Runtime, table: str, fid: int, before_us: int | None = None) -> int:
    column = "ts_us" if table == "readings" else "bucket_us"
    where = "" if before_us is None else f" AND {column} < {before_us}"
    with runtime.engine.connect() as conn:
        return int(conn.execute(text(f"SELECT COUNT(*) FROM {table} WHERE feeder_id = :f"
                                     + where), {"f": fid}).scalar_one())


def five_days(runtime: Runtime, fid: int) -> None:
    """One reading a minute for five days (7,200)."""
    ingest(runtime, fid, [(BASE_US + i * 60_000_000, "screw_torque_nm", float(i % 97))
                          for i in range(5 * 1440)])


def journal_and_calibration(runtime: Runtime, fid: int) -> None:
    with runtime.engine.begin() as conn:
        conn.execute(text("INSERT INTO alarm_journal (feeder_id, rule, event, state, priority, "
                          "actor, message, event_us, recorded_us) VALUES (:f, 'r', 'e', 's', "
                          "'low', 'test', 'old', :t, :t)"), {"f": fid, "t": BASE_US})
        conn.execute(text("INSERT INTO calibrations (feeder_id, k, spread, samples, start_us, "
                          "end_us, accepted_by, created_us, kind, effective_us, note) VALUES "
                          "(:f, 0.3, 0.01, 10, :t, :t, 'test', :t, 'calibration', :t, '')"),
                     {"f": fid, "t": BASE_US})


def test_dry_run_shows_what_prune_then_deletes(history: tuple[Runtime, int]) -> None:  # noqa: F811
    runtime, fid = history
    five_days(runtime, fid)
    journal_and_calibration(runtime, fid)
    cutoff = BASE_US + 3 * DAY_US  # midnight two days before NOW_US
    shown = retention.prune(runtime.engine, KEEP_RAW_2_DAYS, NOW_US, dry_run=True)
    assert shown[0].level == "raw" and shown[0].cutoff_us == cutoff
    assert shown[0].rows == 3 * 1440 and count(runtime, "readings", fid) == 5 * 1440
    done = retention.prune(runtime.engine, KEEP_RAW_2_DAYS, NOW_US)
    assert done[0].rows == 3 * 1440
    assert count(runtime, "readings", fid, before_us=cutoff) == 0
    assert count(runtime, "readings", fid) == 2 * 1440
    assert count(runtime, "readings_1m", fid) == 5 * 1440  # rollups are kept for ever here
    assert [r.rows for r in done[1:]] == [0] * 5
    for table in ("alarm_journal", "calibrations"):
        assert count(runtime, table, fid) == 1


def test_steps_are_bounded_and_the_answer_comes_from_rollups_afterwards(
        history: tuple[Runtime, int], monkeypatch: pytest.MonkeyPatch) -> None:  # noqa: F811
    runtime, fid = history
    five_days(runtime, fid)
    before, _ = answers(runtime, fid, TORQUE, BASE_US, BASE_US + 3 * DAY_US, HOUR_US)
    monkeypatch.setattr(retention, "CHUNK_ROWS", 500)
    report = retention.prune(runtime.engine, KEEP_RAW_2_DAYS, NOW_US)[0]
    if not report.partitions:  # SQLite, or PostgreSQL's default partition: chunked deletes
        assert report.rows == 3 * 1440 and 0 < report.largest_step_rows <= 500
        assert report.steps >= -(-3 * 1440 // 500)
    after, raw = answers(runtime, fid, TORQUE, BASE_US, BASE_US + 3 * DAY_US, HOUR_US)
    assert raw == [] and after == before


def test_a_late_reading_after_retention_is_stored_but_leaves_final_buckets_alone(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    runtime, fid = history
    five_days(runtime, fid)
    retention.prune(runtime.engine, KEEP_RAW_2_DAYS, NOW_US)
    first_hour = text("SELECT value_count, max_value FROM readings_1h WHERE feeder_id = :f "
                      "AND bucket_us = :b")
    with runtime.engine.connect() as conn:
        kept = tuple(conn.execute(first_hour, {"f": fid, "b": BASE_US}).one())
    assert kept == (60, 59.0)
    ingest(runtime, fid, [(BASE_US + 30_000_001, "screw_torque_nm", 1e5)])
    assert count(runtime, "readings", fid, before_us=BASE_US + DAY_US) == 1
    with runtime.engine.connect() as conn:
        assert tuple(conn.execute(first_hour, {"f": fid, "b": BASE_US}).one()) == kept
    planned, _ = answers(runtime, fid, TORQUE, BASE_US, BASE_US + 3 * HOUR_US, HOUR_US)
    assert (planned[0].count, planned[0].max) == kept
    recent, raw = answers(runtime, fid, TORQUE, BASE_US + 4 * DAY_US + 7,
                          BASE_US + 5 * DAY_US, 7 * 60_000_000)
    assert_same_buckets(recent, raw)  # inside the horizon, still exact on any grid


def test_rollup_levels_have_their_own_retention(history: tuple[Runtime, int]) -> None:  # noqa: F811
    runtime, fid = history
    five_days(runtime, fid)
    days = {name: 4.0 for name in LEVEL_NAMES} | {"1h": 0.0}
    reports = {r.level: r for r in retention.prune(runtime.engine, days, NOW_US)}
    cutoff = BASE_US + DAY_US
    assert reports["1m"].rows == 1440 and reports["1h"].cutoff_us is None
    assert count(runtime, "readings_1m", fid, before_us=cutoff) == 0
    assert count(runtime, "readings_1h", fid) == 5 * 24
    planned, _ = answers(runtime, fid, TORQUE, BASE_US, BASE_US + 2 * DAY_US, DAY_US)
    assert [b.count for b in planned] == [1440, 1440]  # the first day from 1 h rows alone


def test_serve_applies_retention_in_the_background(history: tuple[Runtime, int]) -> None:  # noqa: F811
    runtime, fid = history
    five_days(runtime, fid)
    settings = runtime.settings.model_copy(update={"retention_raw_days": 2.0,
                                                   "dispatch_in_serve": False})
    background = Background(Runtime(settings, runtime.engine, runtime.sessions,
                                    runtime.pipeline))
    background.start()
    try:
        deadline = time.monotonic() + 30
        while (count(runtime, "readings", fid) or count(runtime, "readings_5s", fid)) \
                and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        background.stop()
    # all of 2026-01 is older than 2 days of raw and 90 of 1 s, not than 5 years of 1 min
    assert count(runtime, "readings", fid) == count(runtime, "readings_5s", fid) == 0
    assert count(runtime, "readings_1m", fid) == 5 * 1440


def test_postgresql_drops_whole_partitions_and_the_default_takes_any_date(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    runtime, fid = history
    with runtime.engine.begin() as conn:
        if not is_partitioned(conn):
            assert conn.dialect.name == "sqlite"
            return
        ensure_partitions(conn, BASE_US, ahead_days=3)
    five_days(runtime, fid)  # days 0-3 in their partitions, day 4 in the default one
    ingest(runtime, fid, [(BASE_US - 400 * DAY_US, "screw_torque_nm", 5.0)])  # a year before
    with runtime.engine.connect() as conn:
        default = conn.execute(text("SELECT COUNT(*) FROM partitions.readings_default WHERE "
                                    "feeder_id = :f"), {"f": fid}).scalar_one()
    assert default == 1440 + 1
    report = retention.prune(runtime.engine, KEEP_RAW_2_DAYS, NOW_US)[0]
    assert report.partitions == ["readings_p20260101", "readings_p20260102", "readings_p20260103"]
    assert report.rows == 3 * 1440 + 1
    with runtime.engine.begin() as conn:
        names = {p.name for p in partitions(conn)}
        assert "readings_p20260101" not in names and "readings_p20260104" in names
        made = ensure_partitions(conn, BASE_US + 4 * DAY_US, ahead_days=0)
        assert made == ["readings_p20260105"]  # it took the default's rows of that day over
        moved = conn.execute(text("SELECT COUNT(*) FROM partitions.readings_p20260105")).scalar()
    assert moved == 1440
    assert count(runtime, "readings", fid) == 2 * 1440


def test_steps_take_the_write_gate_that_ingest_takes(history: tuple[Runtime, int]) -> None:  # noqa: F811
    """An ingest batch waits on the gate while a deletion step holds it (not in SQLite's busy
    handler), and every engine on one SQLite file shares the one gate."""
    runtime, fid = history
    five_days(runtime, fid)
    if runtime.engine.dialect.name != "sqlite":
        with write_gate(runtime.engine):  # PostgreSQL: a no-op, an ingest goes straight in
            ingest(runtime, fid, [(NOW_US - HOUR_US, "screw_torque_nm", 1.0)])
        return
    other = make_engine(runtime.engine.url.render_as_string(hide_password=False))
    try:
        assert write_gate(other) is write_gate(runtime.engine)
    finally:
        other.dispose()
    stored = threading.Event()

    def write() -> None:
        ingest(runtime, fid, [(NOW_US - HOUR_US, "screw_torque_nm", 1.0)])
        stored.set()

    writer = threading.Thread(target=write)
    with write_gate(runtime.engine):
        writer.start()
        assert not stored.wait(0.3)  # held back by the gate
    writer.join(10)
    assert stored.is_set()


def test_a_step_leaves_the_connection_at_the_engines_synchronous_level(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    """Steps delete with synchronous=NORMAL and no automatic WAL checkpoint on SQLite (the
    explicit one follows outside the gate); the pooled connection goes back FULL with
    SQLite's default autocheckpoint (PostgreSQL's commit settings are left alone)."""
    runtime, fid = history
    five_days(runtime, fid)
    during: list[tuple[int, int]] = []

    def seen(conn: Any, cursor: Any, statement: str, *_: Any) -> None:
        if statement.startswith("DELETE FROM readings") and conn.dialect.name == "sqlite":
            raw = cursor.connection
            during.append((raw.execute("PRAGMA synchronous").fetchone()[0],
                           raw.execute("PRAGMA wal_autocheckpoint").fetchone()[0]))

    event.listen(runtime.engine, "before_cursor_execute", seen)
    try:
        assert retention.prune(runtime.engine, KEEP_RAW_2_DAYS, NOW_US)[0].rows == 3 * 1440
    finally:
        event.remove(runtime.engine, "before_cursor_execute", seen)
    with runtime.engine.connect() as conn:
        if conn.dialect.name == "sqlite":
            assert during and set(during) == {(1, 0)}  # NORMAL, no autocheckpoint
            assert conn.exec_driver_sql("PRAGMA synchronous").scalar_one() == 2  # FULL
            assert conn.exec_driver_sql("PRAGMA wal_autocheckpoint").scalar_one() == 1000
        else:
            assert conn.exec_driver_sql("SHOW synchronous_commit").scalar_one() == "on"


@pytest.mark.parametrize(("seconds", "grows"), [(0.0005, True), (0.05, False)])
def test_the_step_size_follows_the_time_a_step_took(seconds: float, grows: bool) -> None:
    """Fast steps double the next one's rows up to CHUNK_ROWS; slow ones halve it down to
    MIN_STEP_ROWS; a channel's short last step changes nothing."""
    size = retention._StepSize()
    start = size.rows
    size.observe(10, seconds)
    assert size.rows == start
    for _ in range(20):
        size.observe(size.rows, seconds)
    assert size.rows == (retention.CHUNK_ROWS if grows else retention.MIN_STEP_ROWS)
    assert (size.rows > start) is grows
