"""Rollups stay exact under duplicates, re-sends, late readings and concurrent batches, and a
bucketed query answered from them equals the same query computed from raw rows (both engines).
"""

from __future__ import annotations

import threading
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import text

from history_fixtures import (
    BASE_US,
    EPS,
    HOUR_US,
    PRESSURE,
    TORQUE,
    answers,
    assert_same_buckets,
    clear_history,
    history,  # noqa: F401 - the fixture
    ingest,
)
from service.demo import demo_geometry_in
from service.errors import InvalidInputError
from service.feeders import create_feeder, delete_feeder
from service.history.levels import LEVELS
from service.history.partitions import ensure_partitions, is_partitioned
from service.history.planner import origin_of, plan, straddling
from service.history.rollups import rebuild
from service.ingest import batch_all_new
from service.runtime import Runtime
from service.schemas import DriveIn, FeederCreate

SECOND_US = 1_000_000
GRIDS_US = [level.width_us for level in LEVELS]

# a time near some level's grid line (±1 µs, on it, or mid-bucket) or anywhere in 3 h; drawn
# inside [0, 3 h) by construction (a filter rejected most draws: Hypothesis' health check
# failed the test now and then)
near_grid = st.sampled_from(GRIDS_US).flatmap(lambda grid: st.builds(
    lambda k, jitter: (k * grid + jitter) % (3 * HOUR_US), st.integers(0, 3 * HOUR_US // grid),
    st.sampled_from([-1, 0, 1, 499_999])))
offsets = st.one_of(near_grid, st.integers(0, 3 * HOUR_US - 1))
values = st.floats(-1e5, 1e6, allow_nan=False)
channels = st.sampled_from(["screw_torque_nm", "reactor_pressure_pa"])
buckets_us = st.one_of(
    st.sampled_from([250_000, SECOND_US, 7 * SECOND_US, 10 * SECOND_US, 60 * SECOND_US,
                     90 * SECOND_US, 600 * SECOND_US, HOUR_US, 5400 * SECOND_US]),
    st.integers(1, 2 * HOUR_US))


@st.composite
def batches(draw: st.DrawFn) -> list[list[tuple[int, str, float]]]:
    """Batches over one pool of times, so readings repeat within and across batches (the
    same key re-sent with another value, too) and arrive in any order."""
    pool = draw(st.lists(offsets, min_size=1, max_size=40, unique=True))
    reading = st.tuples(st.sampled_from(pool).map(lambda t: BASE_US + t), channels, values)
    return draw(st.lists(st.lists(reading, min_size=1, max_size=40), min_size=1, max_size=6))


@st.composite
def queries(draw: st.DrawFn) -> tuple[int, int, int]:
    bucket = draw(buckets_us)
    start = BASE_US + draw(st.one_of(offsets, st.sampled_from(GRIDS_US).map(lambda g: g * 2)))
    end = start + draw(st.integers(1, 4 * HOUR_US))
    return start, end, bucket


@settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(stream=batches(), asked=st.lists(queries(), min_size=1, max_size=8))
def test_bucketed_answers_equal_raw_answers(history: tuple[Runtime, int],  # noqa: F811
                                            stream: list[list[tuple[int, str, float]]],
                                            asked: list[tuple[int, int, int]]) -> None:
    runtime, fid = history
    clear_history(runtime, fid)
    for batch in stream:
        ingest(runtime, fid, batch)
    for start, end, bucket in asked:
        for channel, align in [(TORQUE, "start"), (PRESSURE, "start"), (TORQUE, "epoch")]:
            origin = origin_of(start, bucket, align)
            planned, raw = answers(runtime, fid, channel, start, end, bucket, origin)
            assert_same_buckets(planned, raw)


def test_dense_history_answers_equal_raw_answers_on_either_anchor(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    """Every rollup level densely filled (3 h at about 2 Hz, irregular times): each query's
    buckets, anchored at its start or on the epoch grid, equal those computed from raw rows.
    The sparse streams above rarely fill a level bucket lying wholly inside a query bucket,
    which is where an anchor mix-up would show."""
    runtime, fid = history
    ingest(runtime, fid, [(BASE_US + i * 500_000 + i * 7919 % 499_000, "screw_torque_nm",
                           ((i * 37) % 101) * 1.5) for i in range(3 * 3600 * 2)])
    ladder = st.sampled_from([s * SECOND_US for s in (5, 10, 30, 60, 90, 300, 600, 900, 3600,
                                                      7200)])

    @settings(max_examples=40, deadline=None, database=None)
    @given(start=offsets, span=st.integers(1, 3 * HOUR_US), bucket=st.one_of(ladder, buckets_us),
           align=st.sampled_from(["start", "epoch"]))
    def same_as_raw(start: int, span: int, bucket: int, align: str) -> None:
        origin = origin_of(BASE_US + start, bucket, align)
        planned, raw = answers(runtime, fid, TORQUE, BASE_US + start, BASE_US + start + span,
                               bucket, origin)
        assert_same_buckets(planned, raw)

    same_as_raw()


def rollup(runtime: Runtime, table: str, fid: int) -> list[Any]:
    with runtime.engine.connect() as conn:
        return [tuple(r) for r in conn.execute(text(
            f"SELECT channel, bucket_us, min_value, max_value, sum_value, value_count FROM "
            f"{table} WHERE feeder_id = :f ORDER BY channel, bucket_us"), {"f": fid})]


def levels_as_rebuilt(runtime: Runtime, fid: int) -> tuple[dict[str, list[Any]],
                                                            dict[str, list[Any]]]:
    """Every level as the hook left it, then as :func:`rebuild` computes it from raw rows."""
    tables = [level.table for level in LEVELS]
    kept = {table: rollup(runtime, table, fid) for table in tables}
    with runtime.engine.begin() as conn:
        for table in tables:
            conn.execute(text(f"DELETE FROM {table} WHERE feeder_id = :f"), {"f": fid})
        rebuild(conn, [fid])
    return kept, {table: rollup(runtime, table, fid) for table in tables}


def test_resends_and_late_readings_leave_every_level_exact(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    runtime, fid = history
    t = BASE_US + 10 * SECOND_US
    ingest(runtime, fid, [(t, "screw_torque_nm", 100.0), (t + 500_000, "screw_torque_nm", 300.0)])
    ingest(runtime, fid, [(t, "screw_torque_nm", 999.0)])  # a re-send with another value
    assert rollup(runtime, "readings_5s", fid) == [(TORQUE, t, 100.0, 300.0, 400.0, 2)]
    late = BASE_US + 2 * HOUR_US - 1  # an hour later first, then one straggler back in time
    ingest(runtime, fid, [(late, "screw_torque_nm", 50.0)])
    ingest(runtime, fid, [(t + 700_000, "screw_torque_nm", 200.0)])
    assert rollup(runtime, "readings_5s", fid)[0] == (TORQUE, t, 100.0, 300.0, 600.0, 3)
    assert rollup(runtime, "readings_1h", fid) == [
        (TORQUE, BASE_US, 100.0, 300.0, 600.0, 3),
        (TORQUE, BASE_US + HOUR_US, 50.0, 50.0, 50.0, 1)]


def test_motor_torque_is_rolled_up_as_converted_screw_torque(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    runtime, fid = history
    ingest(runtime, fid, [(BASE_US + 1, "motor_torque_pct", 40.0)])
    (screw,) = [r for r in rollup(runtime, "readings_1m", fid) if r[0] == TORQUE]
    with runtime.engine.connect() as conn:
        stored = conn.execute(text("SELECT value FROM readings WHERE feeder_id = :f AND "
                                   "channel = :c"), {"f": fid, "c": TORQUE}).scalar_one()
    assert screw[2:] == (stored, stored, stored, 1)


def test_concurrent_batches_of_one_feeder_never_lose_a_reading(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    """Two writers interleaving readings in the same seconds: on PostgreSQL each recomputes
    without seeing the other's uncommitted rows unless the per-feeder lock orders them."""
    runtime, fid = history
    errors: list[BaseException] = []

    def writer(phase: int) -> None:
        try:
            for b in range(25):
                ingest(runtime, fid, [(BASE_US + (b * 20 + i) * 100_000 + phase, "screw_torque_nm",
                                       float(i + phase)) for i in range(20)])
        except BaseException as error:  # reported below, in the test's thread
            errors.append(error)

    threads = [threading.Thread(target=writer, args=(phase,)) for phase in (0, 1)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors
    planned, raw = answers(runtime, fid, TORQUE, BASE_US, BASE_US + 120 * SECOND_US, SECOND_US)
    assert sum(b.count for b in raw) == 2 * 25 * 20
    assert_same_buckets(planned, raw)
    assert sum(r[5] for r in rollup(runtime, "readings_5s", fid)) == 1000


def test_an_aligned_query_reads_one_level_and_a_sliver_at_the_end() -> None:
    steps = plan(BASE_US, BASE_US + 30 * 60 * SECOND_US + 1_500_000, 60 * SECOND_US, {})
    assert [(s.level.name if s.level else "raw", s.ranges) for s in steps] == [
        ("1m", [(BASE_US, BASE_US + 1801_500_000)]),
        ("10s", [(BASE_US + 1800_000_000, BASE_US + 1801_500_000)]),
        ("5s", [(BASE_US + 1800_000_000, BASE_US + 1801_500_000)]),
        ("raw", [(BASE_US + 1800_000_000, BASE_US + 1801_500_000)])]


def test_an_unaligned_grid_costs_a_few_finer_rows_per_boundary() -> None:
    start = BASE_US + 250_000
    steps = plan(start, start + 3 * HOUR_US, HOUR_US, {})
    assert steps[0].level is not None and steps[0].level.name == "1h"
    raw = steps[-1]
    assert raw.level is None
    assert raw.ranges == straddling(start, start + 3 * HOUR_US, HOUR_US, 5 * SECOND_US)
    assert len(raw.ranges) == 4 and all(hi - lo <= 5 * SECOND_US for lo, hi in raw.ranges)


def test_epoch_buckets_off_the_grid_cost_finer_rows_at_the_two_edges_only() -> None:
    """The same window as above with its buckets on whole hours: raw rows are read in the
    5 s buckets holding the window's start and end, not around each of its boundaries."""
    start = BASE_US + 250_000
    end = start + 3 * HOUR_US
    steps = plan(start, end, HOUR_US, {}, origin_us=BASE_US)
    assert steps[0].level is not None and steps[0].level.name == "1h"
    assert steps[-1].level is None
    assert steps[-1].ranges == [(start, BASE_US + 5 * SECOND_US),
                                (end - 250_000, end)]


def test_an_origin_outside_the_first_bucket_is_refused() -> None:
    with pytest.raises(ValueError, match="within one bucket"):
        plan(BASE_US, BASE_US + HOUR_US, 60 * SECOND_US, {}, origin_us=BASE_US - 60 * SECOND_US)
    with pytest.raises(ValueError, match="align must be one of"):
        origin_of(BASE_US, 60 * SECOND_US, "clock")


@pytest.mark.parametrize("bucket_us", [500_000, SECOND_US, 2 * SECOND_US])
def test_buckets_finer_than_the_5_s_level_come_from_raw_rows(bucket_us: int) -> None:
    steps = plan(BASE_US, BASE_US + 10 * SECOND_US, bucket_us, {})
    assert [(s.level, s.ranges) for s in steps] == [(None, [(BASE_US, BASE_US + 10_000_000)])]


def test_a_5_s_bucket_reads_the_5_s_level_alone() -> None:
    steps = plan(BASE_US, BASE_US + 600 * SECOND_US, 5 * SECOND_US, {})
    assert [(s.level.name if s.level else "raw", s.ranges) for s in steps] == [
        ("5s", [(BASE_US, BASE_US + 600 * SECOND_US)])]


def test_bucket_by_bucket_and_grouped_recomputes_agree(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    """The hook recomputes short ranges bucket by bucket (SQLite) and long ones grouped; the
    rebuild, grouped a day at a time, finds every level as the hook left it."""
    runtime, fid = history
    t = BASE_US + 5 * SECOND_US + 123
    ingest(runtime, fid, [(t + i * 750_000, "screw_torque_nm", 100.0 + i % 7) for i in range(200)])
    ingest(runtime, fid, [(t + i * 250_000, "reactor_pressure_pa", 2e5 + i) for i in range(30)])
    ingest(runtime, fid, [(t + 3_000_000, "screw_torque_nm", 55.5),  # one re-send, one late
                          (t + HOUR_US + 42, "screw_torque_nm", 1.25)])
    kept, rebuilt = levels_as_rebuilt(runtime, fid)
    assert sum(r[5] for r in kept["readings_5s"]) == 231
    assert rebuilt == kept


def test_a_batch_locks_only_the_readings_partition_it_reaches(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    """PostgreSQL: the hook's statement over raw readings keeps a custom plan, which prunes the
    partitions before it locks them. In a history of 40 daily partitions a batch holds a lock
    on the one its day falls in, not on all 40 (a generic plan locks every partition at
    executor start, and the shared lock table fills as the kept days grow); a re-sent batch
    with a changed value (the staging path and its lookup of what is held) too."""
    runtime, fid = history
    with runtime.engine.begin() as conn:
        if not is_partitioned(conn):
            assert conn.dialect.name == "sqlite"  # one table: nothing to prune
            return
        ensure_partitions(conn, BASE_US, ahead_days=40)
    held: list[int] = []

    def partitions_locked(conn: Any, _readings: Any) -> None:
        held.append(conn.exec_driver_sql(
            "SELECT COUNT(DISTINCT c.relname) FROM pg_locks l JOIN pg_class c ON c.oid = "
            "l.relation WHERE l.pid = pg_backend_pid() AND c.relname ~ '^readings_p[0-9]+$'"
        ).scalar_one())

    runtime.pipeline.hooks.append(partitions_locked)  # after the rollup hook
    try:
        for day, shift_us, changed in ((3, 0, 0.0), (3, 1, 0.0), (20, 0, 0.0), (3, 0, 0.5)):
            # new readings each time, then the first batch re-sent with one value changed; the
            # same connection again, its statements prepared by then
            ingest(runtime, fid, [(BASE_US + day * 86_400 * SECOND_US + i * 100_000 + shift_us,
                                   "screw_torque_nm", 1.0 + i + (changed if i == 7 else 0.0))
                                  for i in range(50)])
    finally:
        runtime.pipeline.hooks.remove(partitions_locked)
    assert held == [1, 1, 1, 1]


def assert_same_rows(merged: list[Any], rebuilt: list[Any]) -> None:
    """Same buckets, min, max and count; sums equal to the rounding of ``count`` doubles added
    in another order (≤ 4 · count · ε · max |value|, as :func:`assert_same_buckets`)."""
    assert [(r[0], r[1], r[2], r[3], r[5]) for r in merged] == \
        [(r[0], r[1], r[2], r[3], r[5]) for r in rebuilt]
    for m, r in zip(merged, rebuilt, strict=True):
        assert abs(m[4] - r[4]) <= 4 * r[5] * EPS * max(abs(r[2]), abs(r[3])), (m, r)


# readings never repeated within or across batches: every batch is all new and merges
new_streams = st.lists(st.tuples(offsets, channels, values), min_size=1, max_size=120,
                       unique_by=lambda r: (r[0], r[1])).flatmap(
    lambda rows: st.lists(st.integers(1, 40), min_size=1, max_size=6).map(
        lambda cuts: [rows[sum(cuts[:i]):sum(cuts[:i + 1])] for i in range(len(cuts))]
        + [rows[sum(cuts):]]))


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(stream=new_streams)
def test_merging_new_batches_equals_recomputing_every_level(
        history: tuple[Runtime, int],  # noqa: F811
        stream: list[list[tuple[int, str, float]]]) -> None:
    """Batches of readings none of which was stored before (late ones among them, into
    buckets earlier batches filled) add their own aggregates to every level; the levels equal
    a rebuild from raw rows (min, max and count exactly, sums to rounding)."""
    runtime, fid = history
    clear_history(runtime, fid)
    for batch in stream:
        ingest(runtime, fid, [(BASE_US + t, channel, value) for t, channel, value in batch])
    kept, rebuilt = levels_as_rebuilt(runtime, fid)
    for table in kept:
        assert_same_rows(kept[table], rebuilt[table])


def test_only_a_batch_of_readings_all_new_is_told_so(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    """What the hooks learn from :func:`batch_all_new`: a duplicate, a conflicting re-send or
    derived torque whose key holds measured torque each make the batch recompute."""
    runtime, fid = history
    told: list[bool] = []
    runtime.pipeline.hooks.append(lambda conn, readings: told.append(batch_all_new(conn)))
    t = BASE_US + 10 * SECOND_US
    ingest(runtime, fid, [(t, "screw_torque_nm", 1.0), (t + 1, "screw_torque_nm", 2.0)])
    ingest(runtime, fid, [(t + 2, "screw_torque_nm", 3.0), (t, "screw_torque_nm", 1.0)])
    ingest(runtime, fid, [(t + 3, "screw_torque_nm", 4.0), (t + 1, "screw_torque_nm", 9.0)])
    ingest(runtime, fid, [(t + 4, "motor_torque_pct", 40.0)])
    ingest(runtime, fid, [(t + 3, "motor_torque_pct", 40.0)])
    assert told == [True, False, False, True, False]
    with runtime.engine.connect() as conn:
        assert batch_all_new(conn) is False  # outside the pipeline
    kept, rebuilt = levels_as_rebuilt(runtime, fid)
    assert kept == rebuilt
    _, _, low, derived, total, n = kept["readings_5s"][0]  # 1, 2, 3, 4 and derived torque
    assert (low, n, total) == (1.0, 5, 1.0 + 2.0 + 3.0 + 4.0 + derived) and derived > 4.0


def test_deleting_a_feeder_deletes_its_rollups(history: tuple[Runtime, int]) -> None:  # noqa: F811
    """The rollup tables keep no foreign key to cascade from (migration 0009):
    ``delete_feeder`` deletes the feeder's rows at every level itself, and no other's."""
    runtime, fid = history
    with runtime.sessions() as session:
        other = create_feeder(session, FeederCreate(
            name="other", geometry=demo_geometry_in(), drive=DriveIn(
                motor_rated_torque_nm=95.0, gear_ratio=25.0, drive_efficiency=0.92,
                rated_screw_speed_rad_s=6.0)))
        session.commit()
        other_id = other.id
    for feeder in (fid, other_id):
        ingest(runtime, feeder, [(BASE_US + i * SECOND_US, "screw_torque_nm", float(i))
                                 for i in range(100)])
    with runtime.sessions() as session:
        delete_feeder(session, fid)
        session.commit()
    for level in LEVELS:
        assert rollup(runtime, level.table, fid) == []
        assert sum(r[5] for r in rollup(runtime, level.table, other_id)) == 100


def test_a_batch_racing_the_deletion_of_its_feeder_leaves_nothing_behind(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    """A feeder deleted (not yet committed) while a batch of its readings arrives: the batch
    waits (PostgreSQL: on the feeder row the deletion locked; SQLite: on the write lock) and
    is then refused as naming an unknown feeder; no reading or rollup is left for an id the
    next feeder may be given."""
    runtime, fid = history
    deleting, go_on = threading.Event(), threading.Event()
    outcome: dict[str, Any] = {}

    def delete() -> None:
        with runtime.sessions() as session:
            delete_feeder(session, fid)
            session.flush()
            deleting.set()
            go_on.wait(10)
            session.commit()

    def send() -> None:
        try:
            ingest(runtime, fid, [(BASE_US + i * SECOND_US, "screw_torque_nm", 1.0)
                                  for i in range(20)])
            outcome["stored"] = True
        except InvalidInputError as error:
            outcome["refused"] = [p.field for p in error.problems]

    deleter = threading.Thread(target=delete)
    deleter.start()
    assert deleting.wait(10)
    sender = threading.Thread(target=send)
    sender.start()
    sender.join(1.0)
    assert sender.is_alive()  # waiting for the deletion, not storing beside it
    go_on.set()
    deleter.join(10)
    sender.join(10)
    assert outcome == {"refused": [f"readings[{i}].feeder_id" for i in range(20)]}
    with runtime.engine.connect() as conn:
        for table in ("readings", *(level.table for level in LEVELS)):
            assert conn.execute(text(f"SELECT COUNT(*) FROM {table} WHERE feeder_id = :f"),
                                {"f": fid}).scalar_one() == 0, table
