"""Shared pieces of the history tests: a runtime with the demo feeder on each engine, readings
straight into the pipeline, and the raw reference every rollup answer must equal."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from datetime import UTC, datetime

import pytest
from sqlalchemy import select, text

from core.channels import BY_NAME
from core.clock import from_us, to_us
from core.reading import Reading
from service.demo import DEMO_FEEDER, seed_demo
from service.history.levels import LEVELS
from service.readings import BucketRow, bucketed, bucketed_from_raw
from service.runtime import Runtime, build_runtime
from service.settings import Settings
from service.tables import FeederRow

BASE_US = to_us(datetime(2026, 1, 1, tzinfo=UTC))
"""Where the tests' histories start (a UTC midnight, so on every level's grid) [µs]"""
HOUR_US = 3_600_000_000
TORQUE = BY_NAME["screw_torque_nm"].code
PRESSURE = BY_NAME["reactor_pressure_pa"].code
HISTORY_TABLES = ("readings", *(level.table for level in LEVELS), "history_horizons")
EPS = 2.0**-52


@pytest.fixture
def history(db_url: str, tmp_path: object) -> Iterator[tuple[Runtime, int]]:
    """A runtime on the test database (alarms off: the rollup hook runs) and the demo
    feeder's id."""
    runtime = build_runtime(Settings(database_url=db_url, data_dir=tmp_path), alarms=False)
    seed_demo(runtime)
    with runtime.sessions() as session:
        feeder_id = session.scalars(select(FeederRow.id).where(FeederRow.name == DEMO_FEEDER)
                                    ).one()
    yield runtime, feeder_id
    runtime.close()


def clear_history(runtime: Runtime, feeder_id: int) -> None:
    """Forget a feeder's readings, rollups and horizons (between Hypothesis examples)."""
    with runtime.engine.begin() as conn:
        for table in HISTORY_TABLES:
            conn.execute(text(f"DELETE FROM {table} WHERE feeder_id = :f"), {"f": feeder_id})


def ingest(runtime: Runtime, feeder_id: int, rows: Sequence[tuple[int, str, float]],
           source: str = "can") -> None:
    """(ts_us, channel, value) rows through the ingest pipeline, 10,000 a batch."""
    readings = [Reading(feeder_id, from_us(ts), channel, value, source)
                for ts, channel, value in rows]
    for i in range(0, len(readings), 10_000):
        runtime.pipeline.ingest(readings[i:i + 10_000])


def answers(runtime: Runtime, feeder_id: int, channel: int, start_us: int, end_us: int,
            bucket_us: int, origin_us: int | None = None
            ) -> tuple[list[BucketRow], list[BucketRow]]:
    """(from the rollups as planned, from raw rows alone) for one query."""
    with runtime.engine.connect() as conn:
        return (bucketed(conn, feeder_id, channel, start_us, end_us, bucket_us, origin_us),
                bucketed_from_raw(conn, feeder_id, channel, start_us, end_us, bucket_us,
                                  origin_us))


def assert_same_buckets(planned: list[BucketRow], raw: list[BucketRow]) -> None:
    """Same buckets with the same min, max and count; means equal to the rounding of a sum
    of ``count`` doubles added in another order (≤ 4 · count · ε · max |value|)."""
    assert [b.start_us for b in planned] == [b.start_us for b in raw]
    for p, r in zip(planned, raw, strict=True):
        assert (p.min, p.max, p.count) == (r.min, r.max, r.count), (p, r)
        bound = 4 * r.count * EPS * max(abs(r.min), abs(r.max))
        assert abs(p.mean - r.mean) <= bound, (p, r)
