"""Retention: each level (raw readings, each rollup) kept for its own number of days.

Cut-offs are whole UTC days (``floor(now − days)``). Before anything is deleted, the feeder's
horizon for the level moves to the cut-off (``history_horizons``), so the rollup hook stops
recomputing buckets whose raw rows are going and the planner knows where a level ends.

Deletion takes bounded steps, each its own short transaction, with a pause between them:

- PostgreSQL raw readings: a daily partition wholly before the cut-off is dropped
  (``DROP TABLE``, waiting at most ``partitions.LOCK_TIMEOUT_MS`` for its lock); what is left
  before the cut-off (the legacy and default partitions) is deleted like the rest:
- every other table, and SQLite throughout: per (feeder, channel), the oldest rows before the
  cut-off a step at a time, found and deleted along the primary key. A step's end is found
  before it starts (a read: it blocks no writer); the delete itself is one short transaction
  under the database's write gate (:func:`service.db.write_gate`, which ingest batches take
  too), sized from the last steps to hold it about :data:`STEP_TARGET_S`. On SQLite the step
  commits without syncing (``synchronous=NORMAL`` on its connection: a deletion lost to a
  power cut is redone by the next round) and the WAL it wrote is checkpointed after the gate
  is released, so neither a sync nor a checkpoint of retention's pages falls on an ingest.

The alarm journal, calibrations and every other table are never touched.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

from sqlalchemy import Connection, Engine, text

from core.channels import BY_CODE
from service.db import write_gate
from service.history.levels import DAY_US, LEVELS, RAW, floor_to
from service.history.partitions import (
    drop_partition,
    ensure_partitions,
    is_partitioned,
    partition_rows,
    partitions,
)
from service.history.rollups import ADVISORY_LOCK_CLASS
from service.read_cache import batch_for

log = logging.getLogger("plugwatch.retention")

CHUNK_ROWS = 5_000
"""Rows one deletion step removes at most"""
FIRST_STEP_ROWS = 1_000
"""Rows the first step of a round removes"""
MIN_STEP_ROWS = 200
"""Rows a step removes at least (below this the step's fixed cost is all there is)"""
STEP_TARGET_S = 0.003
"""How long a deletion step aims to hold the write gate [s]"""
PAUSE_S = 0.02
"""Pause between deletion steps [s]: lets waiting ingest batches in, and is longer than SQLite's
first few busy-handler sleeps (1, 2, 5, 10 ms) for a writer in another process"""
TABLES = {RAW: ("readings", "ts_us"), **{lv.name: (lv.table, "bucket_us") for lv in LEVELS}}
"""Level → (table, time column)"""


@dataclass
class LevelReport:
    """What retention did (or, with ``dry_run``, would do) to one level."""

    level: str
    cutoff_us: int | None
    """Rows before this go [µs]; None: the level is kept for ever"""
    rows: int = 0
    """Rows deleted (dry run: that would be)"""
    partitions: list[str] = field(default_factory=list)
    """PostgreSQL partitions dropped (dry run: that would be)"""
    steps: int = 0
    """Deletion transactions"""
    longest_step_ms: float = 0.0
    """Longest deletion transaction [ms]"""
    largest_step_rows: int = 0
    """Most rows one deletion transaction removed"""


def cutoffs(days: dict[str, float], now_us: int) -> dict[str, int | None]:
    """Each level's cut-off: the UTC midnight ``days`` before ``now`` (None: kept for ever).

    >>> cutoffs({"raw": 1.5, "5s": 0}, 3 * 86_400_000_000 + 5)["raw"] // 86_400_000_000
    1
    """
    return {level: floor_to(now_us - int(d * DAY_US), DAY_US) if d else None
            for level, d in days.items()}


def prune(engine: Engine, days: dict[str, float], now_us: int, *, dry_run: bool = False,
          stop: threading.Event | None = None) -> list[LevelReport]:
    """Apply the retention policy ``days`` (level → days kept) as of ``now_us``."""
    reports = []
    for level, cutoff in cutoffs(days, now_us).items():
        report = LevelReport(level, cutoff)
        if cutoff is not None:
            if dry_run:
                _preview(engine, report, cutoff)
            else:
                _move_horizons(engine, level, cutoff)
                _drop_partitions(engine, report, cutoff)
                _delete_chunks(engine, report, cutoff, stop)
        reports.append(report)
        if stop is not None and stop.is_set():
            break
    return reports


def _feeders(conn: Connection) -> list[int]:
    return [int(f) for f in conn.execute(text("SELECT id FROM feeders ORDER BY id")).scalars()]


def _move_horizons(engine: Engine, level: str, cutoff_us: int) -> None:
    """Set each feeder's horizon for ``level`` to the cut-off (never back): on PostgreSQL
    under the feeder's rollup lock, so no ingest transaction that read the old horizon is
    still recomputing when rows start to go."""
    with engine.connect() as conn:
        feeders = _feeders(conn)
    for feeder in feeders:
        with engine.begin() as conn:
            if conn.dialect.name == "postgresql":
                conn.execute(text("SELECT pg_advisory_xact_lock(:k, :f)"),
                             {"k": ADVISORY_LOCK_CLASS, "f": feeder})
            conn.execute(text(
                "INSERT INTO history_horizons (feeder_id, level, kept_from_us) VALUES "
                "(:f, :level, :cut) ON CONFLICT (feeder_id, level) DO UPDATE SET kept_from_us "
                "= excluded.kept_from_us WHERE history_horizons.kept_from_us < "
                "excluded.kept_from_us"), {"f": feeder, "level": level, "cut": cutoff_us})


def _expired_partitions(conn: Connection, level: str, cutoff_us: int) -> list[str]:
    if level != RAW or not is_partitioned(conn):
        return []
    return [p.name for p in partitions(conn) if p.hi_us is not None and p.hi_us <= cutoff_us]


def _drop_partitions(engine: Engine, report: LevelReport, cutoff_us: int) -> None:
    with engine.connect() as conn:
        expired = {name: partition_rows(conn, name)
                   for name in _expired_partitions(conn, report.level, cutoff_us)}
    for name, rows in expired.items():
        started = time.perf_counter()
        try:
            with engine.begin() as conn:
                drop_partition(conn, name)
        except Exception as error:  # a lock not granted in time: the next round drops it
            log.warning("retention: partition %s not dropped this round: %s", name, error)
            continue
        report.partitions.append(name)
        report.rows += rows
        _count_step(report, time.perf_counter() - started)


def _count_step(report: LevelReport, seconds: float) -> None:
    report.steps += 1
    report.longest_step_ms = max(report.longest_step_ms, seconds * 1e3)


def _delete_chunks(engine: Engine, report: LevelReport, cutoff_us: int,
                   stop: threading.Event | None) -> None:
    table, column = TABLES[report.level]
    pause = stop or threading.Event()
    size = _StepSize()
    with engine.connect() as conn:
        feeders = _feeders(conn)
    for feeder in feeders:
        for channel in BY_CODE:
            done = False
            while not done and not pause.is_set():
                with engine.connect() as conn:
                    end, done = _step_end(conn, table, column, feeder, channel, cutoff_us,
                                          size.rows)
                deleted, seconds = _delete_before(engine, table, column, feeder, channel, end)
                size.observe(deleted, seconds)
                if deleted:
                    report.rows += deleted
                    report.largest_step_rows = max(report.largest_step_rows, deleted)
                    _count_step(report, seconds)
                    _checkpoint(engine)
                    pause.wait(PAUSE_S)


@dataclass
class _StepSize:
    """Rows for the next step, so that a step takes about :data:`STEP_TARGET_S`."""

    rows: int = field(default_factory=lambda: min(FIRST_STEP_ROWS, CHUNK_ROWS))

    def observe(self, deleted: int, seconds: float) -> None:
        if deleted >= self.rows // 2:  # a channel's short last step says nothing of the rate
            scale = min(2.0, max(0.5, STEP_TARGET_S / max(seconds, 1e-4)))
            self.rows = min(CHUNK_ROWS, max(MIN_STEP_ROWS, int(self.rows * scale)))


def _step_end(conn: Connection, table: str, column: str, feeder: int, channel: int,
              cutoff_us: int, rows: int) -> tuple[int, bool]:
    """Where the step deleting the oldest ≤ ``rows`` rows of a channel before the cut-off
    ends [µs], and whether it is the channel's last."""
    bound = conn.execute(text(
        f"SELECT {column} FROM {table} WHERE feeder_id = :f AND channel = :c AND {column} < :cut "
        f"ORDER BY {column} LIMIT 1 OFFSET :n"),
        {"f": feeder, "c": channel, "cut": cutoff_us, "n": rows}).scalar()
    return (cutoff_us, True) if bound is None else (int(bound), False)


def _delete_before(engine: Engine, table: str, column: str, feeder: int, channel: int,
                   end_us: int) -> tuple[int, float]:
    """Delete one channel's rows before ``end_us`` in one transaction under the write gate:
    (rows, seconds the gate was held)."""
    delete = text(f"DELETE FROM {table} WHERE feeder_id = :f AND channel = :c AND "
                  f"{column} < :end")
    key = {"f": feeder, "c": channel, "end": end_us}
    with batch_for({feeder}), engine.connect() as conn:  # stale: this feeder's cached reads
        sqlite = conn.dialect.name == "sqlite"
        if sqlite:
            own = _pragmas(conn)
            # NORMAL, and no automatic checkpoint in the step's commit (_checkpoint does it
            # after the gate); they can only change outside a transaction
            _set_pragmas(conn, {"synchronous": 1, "wal_autocheckpoint": 0})
        try:
            with write_gate(engine):
                started = time.perf_counter()
                with conn.begin():
                    deleted = int(conn.execute(delete, key).rowcount)
                return deleted, time.perf_counter() - started
        finally:
            if sqlite:  # the pooled connection goes back as the engine set it
                _set_pragmas(conn, own)


STEP_PRAGMAS = ("synchronous", "wal_autocheckpoint")
"""SQLite settings a deletion step changes on its connection, and restores"""


def _pragmas(conn: Connection) -> dict[str, int]:
    return {name: int(conn.exec_driver_sql(f"PRAGMA {name}").scalar_one())
            for name in STEP_PRAGMAS}


def _set_pragmas(conn: Connection, values: dict[str, int]) -> None:
    for name, value in values.items():
        conn.exec_driver_sql(f"PRAGMA {name}={value}")
    conn.commit()


def _checkpoint(engine: Engine) -> None:
    """Copy the WAL retention just wrote into the database file, outside the write gate (a
    passive checkpoint waits for no one), so an ingest's commit never has it to do."""
    if engine.dialect.name == "sqlite":
        with engine.connect() as conn:
            conn.exec_driver_sql("PRAGMA wal_checkpoint(PASSIVE)")


def _preview(engine: Engine, report: LevelReport, cutoff_us: int) -> None:
    table, column = TABLES[report.level]
    with engine.connect() as conn:
        report.partitions = _expired_partitions(conn, report.level, cutoff_us)
        for feeder in _feeders(conn):
            for channel in BY_CODE:
                report.rows += int(conn.execute(text(
                    f"SELECT COUNT(*) FROM {table} WHERE feeder_id = :f AND channel = :c AND "
                    f"{column} < :cut"), {"f": feeder, "c": channel, "cut": cutoff_us}
                ).scalar_one())


def maintain(engine: Engine, days: dict[str, float], now_us: int, *, dry_run: bool = False,
             stop: threading.Event | None = None) -> list[LevelReport]:
    """One round of history upkeep: partitions ahead of need (PostgreSQL), then retention."""
    if not dry_run:
        with engine.begin() as conn:
            if is_partitioned(conn):
                made = ensure_partitions(conn, now_us)
                if made:
                    log.info("partitions created: %s", ", ".join(made))
    return prune(engine, days, now_us, dry_run=dry_run, stop=stop)

