"""Retention: each level (raw readings, each rollup) kept for its own number of days.

Cut-offs are whole UTC days (``floor(now − days)``). Before anything is deleted, the feeder's
horizon for the level moves to the cut-off (``history_horizons``), so the rollup hook stops
recomputing buckets whose raw rows are going and the planner knows where a level ends.

Deletion takes bounded steps, each its own short transaction, with a pause between them:

- PostgreSQL raw readings: a daily partition wholly before the cut-off is dropped
  (``DROP TABLE``, waiting at most ``partitions.LOCK_TIMEOUT_MS`` for its lock); what is left
  before the cut-off (the legacy and default partitions) is deleted like the rest:
- every other table, and SQLite throughout: per (feeder, channel), the oldest
  :data:`CHUNK_ROWS` rows before the cut-off at a time, found and deleted along the primary
  key, so one step holds SQLite's write lock for a few milliseconds.

The alarm journal, calibrations and every other table are never touched.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

from sqlalchemy import Connection, Engine, text

from core.channels import BY_CODE
from service.history.levels import DAY_US, LEVELS, RAW, floor_to
from service.history.partitions import (
    drop_partition,
    ensure_partitions,
    is_partitioned,
    partition_rows,
    partitions,
)
from service.history.rollups import ADVISORY_LOCK_CLASS

log = logging.getLogger("plugwatch.retention")

CHUNK_ROWS = 2_000
"""Rows one deletion step removes at most (a few ms of SQLite's write lock)"""
PAUSE_S = 0.02
"""Pause between deletion steps [s]: longer than SQLite's first few busy-handler sleeps
(1, 2, 5, 10 ms), so an ingest that found a step holding the lock gets it at its next try"""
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


def cutoffs(days: dict[str, float], now_us: int) -> dict[str, int | None]:
    """Each level's cut-off: the UTC midnight ``days`` before ``now`` (None: kept for ever).

    >>> cutoffs({"raw": 1.5, "1s": 0}, 3 * 86_400_000_000 + 5)["raw"] // 86_400_000_000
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
        _count_step(report, started)


def _count_step(report: LevelReport, started: float) -> None:
    report.steps += 1
    report.longest_step_ms = max(report.longest_step_ms, (time.perf_counter() - started) * 1e3)


def _delete_chunks(engine: Engine, report: LevelReport, cutoff_us: int,
                   stop: threading.Event | None) -> None:
    table, column = TABLES[report.level]
    pause = stop or threading.Event()
    with engine.connect() as conn:
        feeders = _feeders(conn)
    for feeder in feeders:
        for channel in BY_CODE:
            done = False
            while not done and not pause.is_set():
                started = time.perf_counter()
                with engine.begin() as conn:
                    deleted, done = _delete_step(conn, table, column, feeder, channel,
                                                 cutoff_us)
                if deleted:
                    report.rows += deleted
                    _count_step(report, started)
                    pause.wait(PAUSE_S)


def _delete_step(conn: Connection, table: str, column: str, feeder: int, channel: int,
                 cutoff_us: int) -> tuple[int, bool]:
    """Delete the oldest ≤ CHUNK_ROWS rows of one channel before the cut-off: (rows, done)."""
    key = {"f": feeder, "c": channel, "cut": cutoff_us, "n": CHUNK_ROWS}
    bound = conn.execute(text(
        f"SELECT {column} FROM {table} WHERE feeder_id = :f AND channel = :c AND {column} < :cut "
        f"ORDER BY {column} LIMIT 1 OFFSET :n"), key).scalar()
    end = cutoff_us if bound is None else int(bound)
    deleted = conn.execute(text(
        f"DELETE FROM {table} WHERE feeder_id = :f AND channel = :c AND {column} < :end"),
        {**key, "end": end}).rowcount
    return int(deleted), bound is None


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

