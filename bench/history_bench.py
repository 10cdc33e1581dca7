"""History at plant scale: trend queries against history size, ingest with and without rollups,
bytes per row, export memory, retention under ingest, the migration's cost.

For each engine (an SQLite file in a temporary directory; a fresh PostgreSQL database, dropped
afterwards) the schema is migrated, the demo feeder seeded, and one channel (screw torque) of
10 Hz history is bulk-loaded through the driver (``executemany`` / ``COPY``) ending at the
current hour, its rollups rebuilt with ``service.history.rollups.rebuild`` (the migration's
backfill). On PostgreSQL the daily partitions for the history's days are created first, as a
service running through them would have.

1. Queries at 1 day of history: windows of 10 min, 1 h, 6 h and 1 d, each with the smallest
   bucket of the ladder (0.5 s, 1, 2, 5, 10, 15, 30 s, 1, 2, 5, 10, 15, 30 min, 1, 2, 6, 12 h,
   1 d) giving at most 2,000 buckets, starting on the bucket grid (as a chart asks) at random
   places in the history; each answer is ``service.readings.query_readings`` (what the route
   calls) serialised to JSON. Then the history grows to ``--days`` (30) and the same windows are
   asked again, plus 7 d and 30 d windows. p95 against the 50 ms target; the ratio of the p95 of
   the same windows at the long history to the short one against 1.5. Windows starting off the
   grid (123,457 µs past it) are timed twice: with their buckets anchored at the start (the
   API's default, ``align=start``) and on the epoch grid (``align=epoch``), both against 50 ms.
2. Ingest: two of the service's pipelines (``build_runtime``: metered, the alarm engine, the
   rollup hook) on the same database, batch for batch alternately, the second with its rollup
   hook taken out; five channels at 10 Hz, batches of 5,000 readings and of 500 (the adapters'
   default): 60 and 600 of them each (the full run), after 2 warm-up batches each. Each run
   writes into hours no other run wrote (``ingest_layout``), so every batch is new, as live
   telemetry is: a re-sent reading would take the rollups' recompute path instead of the merge.
3. Bytes per row: SQLite's ``dbstat`` pages per table; PostgreSQL's ``pg_total_relation_size``
   (heap, index, TOAST; every partition), over the rows each table holds.
4. Export: ``plugwatch export`` of one day and of the whole history to ``/dev/null`` in a child
   process; its peak resident memory (``VmHWM``, read by the child as it exits) and rate.
5. Retention: raw readings cut to 7 days (``service.history.retention.prune``) while a thread
   ingests 500-reading batches; the longest deletion step and the ingest latency meanwhile.
6. Migration: a database at revision 0002 holding ``MIGRATION_ROWS`` readings, upgraded to head.

Writes ``history_bench.md`` and ``history_bench.csv`` to ``--out`` (default docs/benchmarks)::

    python bench/history_bench.py [--quick] [--out DIR]      # plugwatch bench history
    python bench/history_bench.py --ingest-only [--quick]    # the rollup hook's ingest cost only
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as dt
import gc
import math
import os
import platform
import random
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/history_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import psycopg  # noqa: E402
import sqlalchemy  # noqa: E402
from sqlalchemy import Engine, select, text  # noqa: E402

from bench.ingest_bench import PG_ADMIN_DSN, postgres_database  # noqa: E402
from core.clock import from_us, now_us  # noqa: E402
from core.reading import Reading  # noqa: E402
from service.db import make_engine, upgrade  # noqa: E402
from service.demo import DEMO_FEEDER, demo_geometry_in, seed_demo  # noqa: E402
from service.feeders import create_feeder  # noqa: E402
from service.history.levels import DAY_US, LEVELS  # noqa: E402
from service.history.partitions import ensure_partitions  # noqa: E402
from service.history.retention import prune  # noqa: E402
from service.history.rollups import RollupHook, rebuild  # noqa: E402
from service.readings import query_readings  # noqa: E402
from service.runtime import build_runtime  # noqa: E402
from service.schemas import DriveIn, FeederCreate  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.tables import FeederRow  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
STEM = "history_bench"
S = 1_000_000
STEP_US = 100_000
"""10 Hz [µs]"""
LADDER_US = [int(x * S) for x in (0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600,
                                  7200, 21600, 43200, 86400)]
SHORT_SPANS_S = (600, 3600, 6 * 3600, 86400)
LONG_SPANS_S = (7 * 86400, 30 * 86400)
TARGET_P95_MS = 50.0
TARGET_GROWTH = 1.5
TARGET_INGEST_LOSS = 0.10
MAX_BUCKETS = 2000
INGEST_ROUNDS = {5000: 2, 500: 20}
"""Ingest batches per path and size, times ``Config.ingest_batches`` (30 in the full run)"""
INGEST_CHANNELS = ("screw_torque_nm", "reactor_pressure_pa", "screw_speed_rad_s",
                   "motor_current_a", "plug_pressure_pa")
NOMINAL = (340.0, 273e3, 5.0, 60.0, 2.36e6)
MIGRATION_ROWS = 1_000_000
HEADROOM_US = 16 * 3600 * S
"""The history ends this long before the current hour; the ingest runs write into the gap,
each into hours of its own (:func:`ingest_layout`)"""
HOUR_US = 3600 * S


@dataclass(frozen=True)
class Config:
    days: int
    positions: int
    """Windows per span and history size"""
    ingest_batches: int
    export: bool
    out: Path
    quick: bool
    ingest_only: bool = False
    """Only :func:`time_ingest` on an empty history (no page written)"""


def parse_args(argv: list[str] | None) -> Config:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 days of history, few windows")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--ingest-only", action="store_true",
                        help="only the ingest with / without rollups, printed (no page written)")
    args = parser.parse_args(argv)
    if args.quick:
        return Config(2, 3, 4, True, args.out, True, args.ingest_only)
    return Config(30, 20, 30, True, args.out, False, args.ingest_only)


# ----------------------------------------------------------------------------- databases


@contextlib.contextmanager
def database(engine_name: str, tmp: Path) -> Iterator[str]:
    """A SQLite file in ``tmp``, or a fresh PostgreSQL database dropped afterwards."""
    if engine_name == "sqlite":
        yield f"sqlite:///{tmp / 'history.db'}"
        return
    with postgres_database() as url:
        yield url


def prepare(url: str, data_dir: Path) -> tuple[int, int, int]:
    """Migrate; the demo feeder (history) and two more (ingest with / without rollups)."""
    upgrade(url)
    runtime = build_runtime(Settings(database_url=url, data_dir=data_dir))
    try:
        seed_demo(runtime)
        with runtime.sessions() as session:
            ids = [create_feeder(session, FeederCreate(
                name=f"bench ingest {i}", geometry=demo_geometry_in(),
                drive=DriveIn(motor_rated_torque_nm=95.0, gear_ratio=25.0,
                              drive_efficiency=0.92, rated_screw_speed_rad_s=6.0))).id
                   for i in (1, 2)]
            session.commit()
            demo = session.scalars(select(FeederRow.id).where(FeederRow.name == DEMO_FEEDER)).one()
        return demo, ids[0], ids[1]
    finally:
        runtime.close()


def value_at(i: int) -> float:
    """Screw torque with a slow wave and a pseudo-random ripple [N·m]."""
    return 340.0 + 20.0 * math.sin(i / 5000.0) + ((i * 7919) % 1000) / 100.0


def load_days(url: str, feeder: int, first_day_us: int, days: int) -> tuple[int, float]:
    """Bulk-load ``days`` of 10 Hz screw torque from ``first_day_us``; (rows, seconds)."""
    rows_per_day = DAY_US // STEP_US
    started = time.perf_counter()
    if url.startswith("sqlite"):
        conn = sqlite3.connect(sqlalchemy.make_url(url).database or "")
        conn.execute("PRAGMA synchronous=NORMAL")
        for d in range(days):
            lo = first_day_us + d * DAY_US
            conn.executemany("INSERT INTO readings VALUES (?, 1, ?, ?, 1)",
                             ((feeder, lo + i * STEP_US, value_at(i)) for i in range(rows_per_day)))
            conn.commit()
        conn.close()
    else:
        dsn = sqlalchemy.make_url(url).set(drivername="postgresql").render_as_string(False)
        with psycopg.connect(dsn) as pg:
            for d in range(days):
                lo = first_day_us + d * DAY_US
                with pg.cursor() as cur, cur.copy("COPY readings (feeder_id, channel, ts_us, "
                                                  "value, source) FROM STDIN") as copy:
                    for i in range(rows_per_day):
                        copy.write_row((feeder, 1, lo + i * STEP_US, value_at(i), 1))
                pg.commit()
    return days * rows_per_day, time.perf_counter() - started


def analyze(url: str) -> None:
    if url.startswith("postgresql"):
        dsn = sqlalchemy.make_url(url).set(drivername="postgresql").render_as_string(False)
        with psycopg.connect(dsn, autocommit=True) as pg:
            pg.execute("VACUUM ANALYZE")


# ------------------------------------------------------------------------------- queries


@dataclass
class QuerySet:
    label: str
    times_ms: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    """This process's CPU time per query (SQLite: all of it; PostgreSQL: the client's part)"""
    buckets: list[int] = field(default_factory=list)
    per_span: dict[int, list[float]] = field(default_factory=dict)

    @property
    def p95(self) -> float:
        return percentile(self.times_ms, 0.95)


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    pos = q * (len(ordered) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def bucket_for(span_us: int) -> int:
    return next(b for b in LADDER_US if span_us / b <= MAX_BUCKETS)


def windows(spans_s: tuple[int, ...], history_end_us: int, history_us: int, positions: int,
            seed: int, offset_us: int = 0) -> list[tuple[int, int, int]]:
    """(start, end, bucket) on the bucket grid (plus ``offset_us``) inside the history."""
    rng = random.Random(seed)
    out = []
    for span_s in spans_s:
        span, bucket = span_s * S, bucket_for(span_s * S)
        for _ in range(positions):
            latest = history_end_us - span
            start = (latest - rng.randrange(0, max(1, history_us - span))) // bucket * bucket
            out.append((start + offset_us, start + offset_us + span, bucket))
    return out


def time_queries(engine: Engine, feeder: int, label: str,
                 asked: list[tuple[int, int, int]], align: str = "start") -> QuerySet:
    result = QuerySet(label)
    runtime_sessions = sqlalchemy.orm.sessionmaker(engine)
    for start, end, bucket in asked:  # a warm-up round: page cache, prepared plans
        with runtime_sessions() as session:
            query_readings(session, feeder, "screw_torque_nm", start, end, bucket, 10_000, align)
    gc.collect()
    gc.freeze()  # as plugwatch serve does: start-up objects out of the collector's way
    for start, end, bucket in asked:
        with runtime_sessions() as session:
            t0, c0 = time.perf_counter(), time.process_time()
            answer = query_readings(session, feeder, "screw_torque_nm", start, end, bucket,
                                    10_000, align)
            answer.model_dump_json()
            elapsed = (time.perf_counter() - t0) * 1e3
            result.cpu_ms.append((time.process_time() - c0) * 1e3)
        result.times_ms.append(elapsed)
        result.buckets.append(len(answer.buckets or []))
        result.per_span.setdefault((end - start) // S, []).append(elapsed)
    return result


# -------------------------------------------------------------------------------- ingest


@dataclass
class IngestFigures:
    batch: int
    with_rollups_per_s: float
    without_per_s: float

    @property
    def loss(self) -> float:
        return 1.0 - self.with_rollups_per_s / self.without_per_s


def ingest_counts(cfg: Config) -> dict[int, int]:
    """Batch size → batches timed per pipeline."""
    return {batch: cfg.ingest_batches * rounds for batch, rounds in INGEST_ROUNDS.items()}


def ingest_batches(feeder: int, first_us: int, batch: int, count: int,
                   step_us: int = STEP_US) -> list[list[Reading]]:
    """``count`` batches of five channels, each channel every ``step_us`` [µs]."""
    out = []
    for b in range(count):
        rows = []
        for i in range(batch):
            g = b * batch + i
            c = g % len(INGEST_CHANNELS)
            rows.append(Reading(feeder, from_us(first_us + (g // len(INGEST_CHANNELS)) * step_us),
                                INGEST_CHANNELS[c], NOMINAL[c] * (1 + ((g * 7919) % 1000 - 500)
                                                                 / 1e5), "can"))
        out.append(rows)
    return out


def ingest_span_us(batch: int, count: int) -> int:
    """The time :func:`time_ingest` writes over with ``count`` batches of ``batch`` [µs]."""
    return (count + 2) * batch // len(INGEST_CHANNELS) * STEP_US


def ingest_layout(history_end_us: int, counts: dict[int, int]) -> tuple[dict[int, int], int]:
    """Where each ingest run starts (batch size → time [µs]) and where the retention run's
    writer starts: one after the other on whole hours, so no run writes a reading another
    stored (that batch would be a re-send, taking the recompute path instead of the merge).

    >>> starts, writer = ingest_layout(0, {5000: 60, 500: 600})
    >>> {b: t // HOUR_US for b, t in starts.items()}, writer // HOUR_US
    ({5000: 0, 500: 2}, 4)
    """
    starts, at = {}, history_end_us
    for batch, count in counts.items():
        starts[batch] = at
        at = -(-(at + ingest_span_us(batch, count)) // HOUR_US) * HOUR_US
    return starts, at


def time_ingest(url: str, data_dir: Path, feeders: tuple[int, int], first_us: int, batch: int,
                count: int) -> IngestFigures:
    """Alternate batches (which goes first alternating too) between two of the service's
    pipelines (``build_runtime``: metered, alarms, rollups) that differ only in the second
    having no rollup hook."""
    runtimes = [build_runtime(Settings(database_url=url, data_dir=data_dir)) for _ in feeders]
    plain = runtimes[1].pipeline
    plain.hooks[:] = [hook for hook in plain.hooks if not isinstance(hook, RollupHook)]
    with_rollups, without = (ingest_batches(f, first_us, batch, count + 2) for f in feeders)
    spent = {"with": 0.0, "without": 0.0}
    gc.collect()
    gc.freeze()  # as plugwatch serve does: start-up objects out of the collector's way
    try:
        for i in range(count + 2):
            order = [("with", runtimes[0].pipeline, with_rollups), ("without", plain, without)]
            for name, pipeline, batches in order if i % 2 else order[::-1]:  # no order bias
                t0 = time.perf_counter()
                pipeline.ingest(batches[i])
                if i >= 2:
                    spent[name] += time.perf_counter() - t0
    finally:
        for runtime in runtimes:
            runtime.close()
    return IngestFigures(batch, batch * count / spent["with"], batch * count / spent["without"])


# ---------------------------------------------------------------------------- bytes, export


def bytes_per_row(url: str, engine: Engine) -> dict[str, tuple[int, int]]:
    """table → (bytes, rows)."""
    tables = ["readings", *(level.table for level in LEVELS)]
    out = {}
    with engine.connect() as conn:
        for table in tables:
            rows = int(conn.execute(text(f"SELECT COUNT(*) FROM {table}")).scalar_one())
            if url.startswith("sqlite"):
                size = conn.execute(text("SELECT SUM(pgsize) FROM dbstat WHERE name = :t"),
                                    {"t": table}).scalar()
            else:
                size = conn.execute(text(  # a plain table is no partition tree
                    "SELECT COALESCE((SELECT SUM(pg_total_relation_size(relid)) FROM "
                    "pg_partition_tree(CAST(:t AS regclass))), "
                    "pg_total_relation_size(CAST(:t AS regclass)))"), {"t": table}).scalar()
            out[table] = (int(size or 0), rows)
    return out


@dataclass
class ExportFigures:
    label: str
    rows: int
    seconds: float
    peak_rss_mb: float


PEAK_RSS = ("import atexit, sys\n"
            "def peak():\n"
            "    status = open('/proc/self/status').read()\n"
            "    print('VmHWM', status.split('VmHWM:')[1].split()[0], file=sys.stderr)\n"
            "atexit.register(peak)\n"
            "from cli import main\n"
            "raise SystemExit(main(sys.argv[1:]))\n")
"""``plugwatch`` that reports its peak resident memory (``VmHWM`` [kB], of its own image:
``ru_maxrss`` of a child would count the parent's pages it shared before ``exec``)"""


def time_export(url: str, data_dir: Path, feeder: int, start_us: int, end_us: int,
                label: str) -> ExportFigures:
    env = {**os.environ, "PLUGWATCH_DATABASE_URL": url, "PLUGWATCH_DATA_DIR": str(data_dir)}
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", PEAK_RSS, "export", "--feeder-id", str(feeder), "--channel",
         "screw_torque_nm", "--start", from_us(start_us).isoformat(), "--end",
         from_us(end_us).isoformat(), "-o", os.devnull], cwd=REPO_ROOT, env=env,
        capture_output=True, text=True, check=True)
    seconds = time.perf_counter() - t0
    peak_kb = int(done.stderr.split("VmHWM")[-1].split()[0])
    rows = (end_us - start_us) // STEP_US
    return ExportFigures(label, rows, seconds, peak_kb / 1024)


# ----------------------------------------------------------------------------- retention


@dataclass
class RetentionFigures:
    rows: int
    partitions: int
    seconds: float
    steps: int
    longest_step_ms: float
    largest_step_rows: int
    ingest_p99_before_ms: float
    ingest_max_before_ms: float
    ingest_p99_during_ms: float
    ingest_max_during_ms: float
    batches_during: int
    longest_gate_wait_ms: float
    """Longest an ingest batch waited on the write gate for a retention step (SQLite) [ms]"""


@dataclass
class Timeline:
    """Each ingest batch's (start, end) [perf_counter s] and how long it waited on the gate."""

    batches: list[tuple[float, float]] = field(default_factory=list)
    gate_waits_s: list[tuple[float, float]] = field(default_factory=list)

    def latencies_ms(self, lo: float = -math.inf, hi: float = math.inf) -> list[float]:
        return [(b - a) * 1e3 for a, b in self.batches if b > lo and a < hi]


@contextlib.contextmanager
def timed_gate(timeline: Timeline) -> Iterator[None]:
    """Record how long each ingest batch waits on the write gate (the bench's instrument)."""
    import service.ingest as ingest_module

    real = ingest_module.__dict__["write_gate"]

    @contextlib.contextmanager
    def gate(engine: Engine) -> Iterator[None]:
        t0 = time.perf_counter()
        with real(engine):
            timeline.gate_waits_s.append((t0, time.perf_counter() - t0))
            yield

    ingest_module.__dict__["write_gate"] = gate
    try:
        yield
    finally:
        ingest_module.__dict__["write_gate"] = real


def ingest_latencies(url: str, data_dir: Path, feeder: int, first_us: int,
                     keep_going: Callable[[], bool], limit: int, timeline: Timeline) -> None:
    """500-reading batches (a batch, then 20 ms idle every other one) until told to stop;
    each channel at 100 Hz, so an hour of headroom holds 3,600 batches."""
    runtime = build_runtime(Settings(database_url=url, data_dir=data_dir))
    try:
        for i in range(limit):
            if not keep_going():
                break
            batch = ingest_batches(feeder, first_us + i * S, 500, 1, 10_000)[0]
            t0 = time.perf_counter()
            runtime.pipeline.ingest(batch)
            timeline.batches.append((t0, time.perf_counter()))
            time.sleep(0.02 if i % 2 else 0.0)
    finally:
        runtime.close()


def time_retention(url: str, data_dir: Path, engine: Engine, feeder: int, writer: int,
                   history_end_us: int, base: int) -> RetentionFigures:
    """Cut ``feeder``'s raw history to 7 days while ``writer`` ingests (into the headroom from
    ``base`` [µs]): latencies of the batches that overlapped the pruning against 60 batches
    before it."""
    before, during = Timeline(), Timeline()
    ingest_latencies(url, data_dir, writer, base, lambda: True, 60, before)
    done = threading.Event()
    with timed_gate(during):
        worker = threading.Thread(target=ingest_latencies, args=(
            url, data_dir, writer, base + 600 * S, lambda: not done.is_set(), 30_000, during))
        worker.start()
        while len(during.batches) < 10 and worker.is_alive():
            time.sleep(0.01)
        t0 = time.perf_counter()
        days = {level: 0.0 for level in ("raw", *(lv.name for lv in LEVELS))}
        days["raw"] = 7.0
        reports = prune(engine, days, history_end_us)
        t1 = time.perf_counter()
        done.set()
        worker.join()
    raw = reports[0]
    overlapping = during.latencies_ms(t0, t1)
    waits = [w * 1e3 for at, w in during.gate_waits_s if t0 <= at < t1]
    return RetentionFigures(raw.rows, len(raw.partitions), t1 - t0, raw.steps,
                            raw.longest_step_ms, raw.largest_step_rows,
                            percentile(before.latencies_ms(), 0.99),
                            max(before.latencies_ms()), percentile(overlapping, 0.99),
                            max(overlapping, default=float("nan")), len(overlapping),
                            max(waits, default=0.0))


# ----------------------------------------------------------------------------- migration


def time_migration(engine_name: str, tmp: Path) -> float:
    """Seconds per million readings to upgrade 0002 → head."""
    with database(engine_name, tmp / "migration") if engine_name == "postgresql" else \
            contextlib.nullcontext(f"sqlite:///{tmp / 'migration.db'}") as url:
        upgrade(url, "0002")
        engine = make_engine(url)
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO feeders (id, name, geometry, motor_rated_torque_nm, "
                              "gear_ratio, drive_efficiency, rated_screw_speed_rad_s, "
                              "trailing_flight, created_us) VALUES (1, 'm', '{}', 95, 25, "
                              "0.92, 6, true, 0)"))
        engine.dispose()
        start = (now_us() // DAY_US - 5) * DAY_US
        _load_rows(url, start, MIGRATION_ROWS)
        t0 = time.perf_counter()
        upgrade(url)
        return (time.perf_counter() - t0) / (MIGRATION_ROWS / 1e6)


def _load_rows(url: str, start_us: int, rows: int) -> None:
    if url.startswith("sqlite"):
        conn = sqlite3.connect(sqlalchemy.make_url(url).database or "")
        conn.executemany("INSERT INTO readings VALUES (1, 1, ?, ?, 1)",
                         ((start_us + i * STEP_US, value_at(i)) for i in range(rows)))
        conn.commit()
        conn.close()
        return
    dsn = sqlalchemy.make_url(url).set(drivername="postgresql").render_as_string(False)
    with psycopg.connect(dsn) as pg, pg.cursor() as cur, cur.copy(
            "COPY readings (feeder_id, channel, ts_us, value, source) FROM STDIN") as copy:
        for i in range(rows):
            copy.write_row((1, 1, start_us + i * STEP_US, value_at(i), 1))


# ---------------------------------------------------------------------------------- run


@dataclass
class EngineResult:
    engine: str
    short: QuerySet
    long_same: QuerySet
    long_all: QuerySet
    unaligned: QuerySet
    epoch: QuerySet
    ingest: list[IngestFigures]
    sizes: dict[str, tuple[int, int]]
    rebuild_s_per_million: float
    load_rows_per_s: float
    exports: list[ExportFigures]
    retention: RetentionFigures
    migration_s_per_million: float


def run_engine(engine_name: str, cfg: Config) -> EngineResult:
    print(f"== {engine_name}", flush=True)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        with database(engine_name, tmp) as url:
            return _run_on(engine_name, url, tmp, cfg)


def _run_on(engine_name: str, url: str, tmp: Path, cfg: Config) -> EngineResult:
    demo, with_id, without_id = prepare(url, tmp)
    end_us = now_us() // (3600 * S) * (3600 * S) - HEADROOM_US
    first_day = end_us - DAY_US
    engine = make_engine(url)
    if engine_name == "postgresql":
        with engine.begin() as conn:
            ensure_partitions(conn, end_us - cfg.days * DAY_US, ahead_days=cfg.days + 7)
    rows, seconds = load_days(url, demo, first_day, 1)
    t0 = time.perf_counter()
    with engine.begin() as conn:
        rebuild(conn, [demo])
    rebuild_rate = (time.perf_counter() - t0) / (rows / 1e6)
    analyze(url)
    same = windows(SHORT_SPANS_S, end_us, DAY_US, cfg.positions, seed=1)
    short = time_queries(engine, demo, "1 day of history", same)
    print(f"  1 day: p95 {short.p95:.1f} ms", flush=True)
    more, more_s = load_days(url, demo, end_us - cfg.days * DAY_US, cfg.days - 1)
    with engine.begin() as conn:
        rebuild(conn, [demo])
    analyze(url)
    long_same = time_queries(engine, demo, f"{cfg.days} days, same windows", same)
    spans = SHORT_SPANS_S + tuple(s for s in LONG_SPANS_S if s * S <= cfg.days * DAY_US)
    everything = windows(spans, end_us, cfg.days * DAY_US, cfg.positions, seed=2)
    long_all = time_queries(engine, demo, f"{cfg.days} days, all windows", everything)
    unaligned = time_queries(engine, demo, f"{cfg.days} days, starts off the grid", windows(
        spans, end_us - S, cfg.days * DAY_US - S, max(2, cfg.positions // 4), seed=3,
        offset_us=123_457))
    epoch = time_queries(engine, demo, f"{cfg.days} days, off the grid, align=epoch", windows(
        spans, end_us - S, cfg.days * DAY_US - S, cfg.positions, seed=4, offset_us=123_457),
        align="epoch")
    print(f"  {cfg.days} days: p95 {long_all.p95:.1f} ms; off the grid {unaligned.p95:.1f} ms, "
          f"align=epoch {epoch.p95:.1f} ms", flush=True)
    starts, writer_us = ingest_layout(end_us, ingest_counts(cfg))
    ingest = [time_ingest(url, tmp, (with_id, without_id), first, batch, count)
              for (batch, count), first in zip(ingest_counts(cfg).items(), starts.values(),
                                               strict=True)]
    print(f"  ingest: {[round(f.loss, 3) for f in ingest]}", flush=True)
    sizes = bytes_per_row(url, engine)
    exports = [time_export(url, tmp, demo, first_day, end_us, "1 day"),
               time_export(url, tmp, demo, end_us - cfg.days * DAY_US, end_us,
                           f"{cfg.days} days")] if cfg.export else []
    retention = time_retention(url, tmp, engine, demo, with_id, end_us, writer_us)
    engine.dispose()
    migration = time_migration(engine_name, tmp)
    return EngineResult(engine_name, short, long_same, long_all, unaligned, epoch, ingest, sizes,
                        rebuild_rate, (rows + more) / (seconds + more_s), exports, retention,
                        migration)


# -------------------------------------------------------------------------------- output


def verdict(met: bool) -> str:
    return "met" if met else "**NOT met**"


def machine_lines(started: dt.datetime) -> list[str]:
    pg = "?"
    with contextlib.suppress(Exception), psycopg.connect(PG_ADMIN_DSN) as conn:
        pg = str(conn.execute("SHOW server_version").fetchone()[0])  # type: ignore[index]
    load = os.getloadavg()
    return [f"- Date: {started:%Y-%m-%d %H:%M} UTC; run: `python bench/history_bench.py`",
            f"- Machine: {platform.platform()}, {platform.machine()}, os.cpu_count() = "
            f"{os.cpu_count()}, shared with other work (load average at the end: "
            f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f})",
            f"- Python {platform.python_version()}, SQLite {sqlite3.sqlite_version}, "
            f"PostgreSQL {pg}, SQLAlchemy {sqlalchemy.__version__}, psycopg {psycopg.__version__}"]


def write_csv(results: list[EngineResult], path: Path) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["engine", "series", "span_s", "queries", "p50_ms", "p95_ms", "max_ms"])
        for r in results:
            for qs in (r.short, r.long_same, r.long_all, r.unaligned, r.epoch):
                for span, times in sorted(qs.per_span.items()):
                    w.writerow([r.engine, qs.label, span, len(times),
                                f"{percentile(times, 0.5):.2f}", f"{percentile(times, 0.95):.2f}",
                                f"{max(times):.2f}"])


def write_markdown(results: list[EngineResult], cfg: Config, started: dt.datetime,
                   path: Path) -> None:
    lines = ["# History benchmark: trend queries against history size, ingest with rollups, "
             "bytes, export, retention", "",
             "Generated by `bench/history_bench.py` (method in its docstring); every ratio "
             "compares figures from this one run.", "", *machine_lines(started), "",
             "## Targets", ""]
    for r in results:
        growth = r.long_same.p95 / r.short.p95
        worst = max(r.short.p95, r.long_all.p95)
        lines += [
            f"- {r.engine}, any window of ≤ 2,000 buckets starting on its bucket grid in ≤ 50 "
            f"ms p95: "
            f"{verdict(worst <= TARGET_P95_MS)} — p95 {r.short.p95:.1f} ms at 1 day, "
            f"{r.long_all.p95:.1f} ms at {cfg.days} days ({len(r.long_all.times_ms)} windows, "
            f"10 min to {max(r.long_all.per_span) // 86400} d); this process's CPU per query "
            f"p95 {percentile(r.short.cpu_ms, 0.95):.1f} / "
            f"{percentile(r.long_all.cpu_ms, 0.95):.1f} ms.",
            f"- {r.engine}, any window of ≤ 2,000 buckets on the epoch grid (`align=epoch`), "
            f"starting anywhere (here 123,457 µs past the grid, {cfg.days} days of history), in "
            f"≤ 50 ms p95: {verdict(r.epoch.p95 <= TARGET_P95_MS)} — p95 {r.epoch.p95:.1f} ms "
            f"({len(r.epoch.times_ms)} windows): with buckets of a multiple of 5 s, raw "
            f"readings only in the 5 s buckets holding the window's start and end (the 10 min "
            f"and 1 h windows' 0.5 s and 2 s buckets come from raw rows on either anchor).",
            f"- {r.engine}, the same windows at {cfg.days} days / at 1 day ≤ 1.5: "
            f"{verdict(growth <= TARGET_GROWTH)} — {growth:.2f} (p95 {r.long_same.p95:.1f} / "
            f"{r.short.p95:.1f} ms).",
            *(f"- {r.engine}, ingest with rollups within 10 % of without, batches of "
              f"{f.batch:,}: {verdict(f.loss <= TARGET_INGEST_LOSS)} — {f.with_rollups_per_s:,.0f}"
              f" against {f.without_per_s:,.0f} readings/s ({f.loss:+.1%})." for f in r.ingest)]
    lines += ["", "## Buckets anchored at a start off the grid (`align=start`, the default)", "",
              "Every bucket boundary then splits a 5 s bucket, whose raw readings are read "
              "(docs/storage.md, \"Answering a bucketed query\"); a chart asks for buckets on "
              "the grid: `align=epoch`, or a start on the grid, as the control-room page does.",
              ""]
    lines += [f"- {r.engine}: p95 {r.unaligned.p95:.1f} ms over the same kind of windows "
              f"({len(r.unaligned.times_ms)} windows), "
              f"{'within' if r.unaligned.p95 <= TARGET_P95_MS else 'over'} 50 ms, against "
              f"{r.epoch.p95:.1f} ms with `align=epoch`." for r in results]
    lines += ["", "## Query time per window span", "",
              "| engine | history | span | bucket | queries | p50 [ms] | p95 [ms] | max [ms] |",
              "| --- | --- | --- | --- | ---: | ---: | ---: | ---: |"]
    for r in results:
        for qs in (r.short, r.long_all, r.unaligned, r.epoch):
            for span, times in sorted(qs.per_span.items()):
                lines.append(f"| {r.engine} | {qs.label} | {span_label(span)} | "
                             f"{bucket_for(span * S) / S:g} s | {len(times)} | "
                             f"{percentile(times, 0.5):.1f} | {percentile(times, 0.95):.1f} | "
                             f"{max(times):.1f} |")
    lines += ["", "## Storage", "",
              "| engine | table | rows | bytes | bytes / row |",
              "| --- | --- | ---: | ---: | ---: |"]
    for r in results:
        for table, (size, rows) in r.sizes.items():
            lines.append(f"| {r.engine} | `{table}` | {rows:,} | {size:,} | "
                         f"{size / rows if rows else float('nan'):.1f} |")
    lines += ["", "## Export, retention, bulk load, migration", "",
              "| engine | what | figure |", "| --- | --- | --- |"]
    for r in results:
        for e in r.exports:
            lines.append(f"| {r.engine} | `plugwatch export`, {e.label} ({e.rows:,} rows) | peak "
                         f"RSS {e.peak_rss_mb:.0f} MB, {e.rows / e.seconds:,.0f} rows/s |")
        t = r.retention
        lines += [f"| {r.engine} | retention: raw cut to 7 days | {t.rows:,} rows "
                  f"({t.partitions} partitions dropped) in {t.seconds:.1f} s "
                  f"({t.rows / t.seconds:,.0f} rows/s), {t.steps:,} steps of at most "
                  f"{t.largest_step_rows:,} rows, longest step {t.longest_step_ms:.1f} ms |",
                  f"| {r.engine} | ingest of 500 while retention runs ({t.batches_during:,} "
                  f"batches; before it: 60) | p99 {t.ingest_p99_during_ms:.1f} ms, max "
                  f"{t.ingest_max_during_ms:.1f} ms (before: p99 {t.ingest_p99_before_ms:.1f}, "
                  f"max {t.ingest_max_before_ms:.1f} ms); longest wait of a batch for a "
                  f"retention step on the write gate {t.longest_gate_wait_ms:.1f} ms |",
                  f"| {r.engine} | bulk load through the driver | "
                  f"{r.load_rows_per_s:,.0f} rows/s |",
                  f"| {r.engine} | rollup rebuild (the migration's backfill) | "
                  f"{r.rebuild_s_per_million:.2f} s per million readings |",
                  f"| {r.engine} | migration 0002 → head with {MIGRATION_ROWS:,} readings | "
                  f"{r.migration_s_per_million:.2f} s per million readings |"]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def span_label(span_s: int) -> str:
    for unit, size in (("d", 86400), ("h", 3600), ("min", 60)):
        if span_s % size == 0:
            return f"{span_s // size} {unit}"
    return f"{span_s} s"


def ingest_only(engine_name: str, cfg: Config) -> list[IngestFigures]:
    """The ingest part alone, on a history holding only the demo seed."""
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        with database(engine_name, tmp) as url:
            _, with_id, without_id = prepare(url, tmp)
            end_us = now_us() // (3600 * S) * (3600 * S) - HEADROOM_US
            if engine_name == "postgresql":
                engine = make_engine(url)
                with engine.begin() as conn:
                    ensure_partitions(conn, end_us - DAY_US, ahead_days=7)
                engine.dispose()
            starts, _ = ingest_layout(end_us, ingest_counts(cfg))
            return [time_ingest(url, tmp, (with_id, without_id), starts[batch], batch, count)
                    for batch, count in ingest_counts(cfg).items()]


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    if cfg.ingest_only:
        for name in ("sqlite", "postgresql"):
            for f in ingest_only(name, cfg):
                print(f"{name} batch {f.batch}: loss {f.loss:.3f} ({f.with_rollups_per_s:,.0f} "
                      f"with rollups vs {f.without_per_s:,.0f} without, readings/s)", flush=True)
        return 0
    started = dt.datetime.now(dt.UTC)
    results = [run_engine(name, cfg) for name in ("sqlite", "postgresql")]
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_csv(results, cfg.out / f"{STEM}.csv")
    write_markdown(results, cfg, started, cfg.out / f"{STEM}.md")
    print((cfg.out / f"{STEM}.md").read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
