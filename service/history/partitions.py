"""PostgreSQL: ``readings`` in native range partitions of one UTC day, so retention drops them.

Partitions live in the ``partitions`` schema (``partitions.readings_p20270105`` holds
2027-01-05), beside two special ones: ``readings_legacy`` holds everything before the day the
migration ran (the old table, attached without a rewrite), and ``readings_default`` takes any
reading no partition covers, so none is ever refused for its date. The service creates
partitions :data:`AHEAD_DAYS` ahead of need (:func:`ensure_partitions`, run by ``serve`` and
by ``plugwatch db upgrade`` / ``db prune``). A partition created for a day the default
partition already holds rows of takes those rows over before it is attached.

DDL waits at most :data:`LOCK_TIMEOUT_MS` for its lock, so it never queues in front of the
ingest for longer; a round that times out is retried by the next one.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import Connection, text

from core.clock import now_us as clock_now_us
from service.history.levels import DAY_US, floor_to

SCHEMA = "partitions"
PARENT = "readings"
DEFAULT = "readings_default"
LEGACY = "readings_legacy"
AHEAD_DAYS = 7
"""Days of partitions kept ready beyond today [d]"""
LOCK_TIMEOUT_MS = 500
"""Longest wait of partition DDL for its lock [ms]"""


@dataclass(frozen=True, slots=True)
class Partition:
    """One partition of ``readings`` and the half-open range of ``ts_us`` it holds."""

    name: str
    lo_us: int | None
    """Lower bound [µs]; None: unbounded (the legacy and default partitions)"""
    hi_us: int | None
    """Upper bound [µs]; None: unbounded (the default partition)"""

    @property
    def is_default(self) -> bool:
        return self.lo_us is None and self.hi_us is None


def is_partitioned(conn: Connection) -> bool:
    """Whether ``readings`` is a partitioned table (PostgreSQL after migration 0006)."""
    if conn.dialect.name != "postgresql":
        return False
    kind = conn.execute(text("SELECT relkind FROM pg_class WHERE oid = 'public.readings'::regclass"
                             )).scalar()
    return str(kind) == "p"


_BOUND = re.compile(r"FROM \((.+?)\) TO \((.+?)\)")


def _bound(value: str) -> int | None:
    value = value.strip("' ")
    return None if value in ("MINVALUE", "MAXVALUE") else int(value)


def partitions(conn: Connection) -> list[Partition]:
    """Every partition of ``readings``, ordered by lower bound (the default one last)."""
    rows = conn.execute(text(
        "SELECT c.relname, pg_get_expr(c.relpartbound, c.oid) FROM pg_inherits i "
        "JOIN pg_class c ON c.oid = i.inhrelid WHERE i.inhparent = 'public.readings'::regclass"))
    found = []
    for name, bound in rows:
        match = _BOUND.search(bound)
        found.append(Partition(name, *(map(_bound, match.groups()) if match else (None, None))))
    return sorted(found, key=lambda p: (p.is_default, p.lo_us is not None, p.lo_us or 0))


def day_name(day_us: int) -> str:
    """``readings_pYYYYMMDD`` for the partition of the UTC day starting at ``day_us``."""
    return f"readings_p{datetime.fromtimestamp(day_us / 1e6, UTC):%Y%m%d}"


def _covered(existing: list[Partition], day_us: int) -> bool:
    return any((p.lo_us is None or p.lo_us <= day_us) and p.hi_us is not None
               and day_us < p.hi_us for p in existing)


def ensure_partitions(conn: Connection, now_us: int, ahead_days: int = AHEAD_DAYS) -> list[str]:
    """Create the daily partitions from today to ``ahead_days`` ahead that are missing;
    returns their names. The caller commits."""
    existing = partitions(conn)
    made = []
    today = floor_to(now_us, DAY_US)
    for day in range(today, today + (ahead_days + 1) * DAY_US, DAY_US):
        if not _covered(existing, day):
            made.append(create_partition(conn, day, day + DAY_US))
    return made


def create_partition(conn: Connection, lo_us: int, hi_us: int) -> str:
    """Create and attach the partition for [lo, hi), taking over the default partition's
    rows in that range (attaching would fail while the default holds any)."""
    name = day_name(lo_us)
    table = f"{SCHEMA}.{name}"
    conn.execute(text(f"SET LOCAL lock_timeout = {LOCK_TIMEOUT_MS}"))
    conn.execute(text(f"CREATE TABLE {table} (LIKE public.{PARENT} INCLUDING DEFAULTS "
                      "INCLUDING STORAGE)"))
    conn.execute(text(f"WITH moved AS (DELETE FROM {SCHEMA}.{DEFAULT} WHERE ts_us >= {lo_us} "
                      f"AND ts_us < {hi_us} RETURNING *) INSERT INTO {table} SELECT * FROM moved"))
    # a valid CHECK proving the range spares ATTACH a scan of the new table
    conn.execute(text(f"ALTER TABLE {table} ADD CONSTRAINT {name}_range CHECK (ts_us >= {lo_us} "
                      f"AND ts_us < {hi_us})"))
    conn.execute(text(f"ALTER TABLE public.{PARENT} ATTACH PARTITION {table} FOR VALUES FROM "
                      f"({lo_us}) TO ({hi_us})"))
    conn.execute(text(f"ALTER TABLE {table} DROP CONSTRAINT {name}_range"))
    return name


def drop_partition(conn: Connection, name: str) -> None:
    """Drop one partition (retention: its every row is older than the raw cut-off)."""
    conn.execute(text(f"SET LOCAL lock_timeout = {LOCK_TIMEOUT_MS}"))
    conn.execute(text(f"DROP TABLE {SCHEMA}.{name}"))


def partition_rows(conn: Connection, name: str) -> int:
    """How many readings one partition holds (for ``db prune --dry-run``)."""
    return int(conn.execute(text(f"SELECT COUNT(*) FROM {SCHEMA}.{name}")).scalar_one())


# ------------------------------------------------------------------- migration 0006 (PostgreSQL)


def partition_readings(conn: Connection, now_us: int | None = None) -> None:
    """Turn the plain ``readings`` table into the partitioned one without rewriting it.

    An empty table is simply replaced. A filled one becomes the partition of everything
    before tomorrow (UTC): one validated CHECK constraint (a sequential scan, no rewrite) lets
    ATTACH skip its own scan, and its primary key becomes the partition's share of the new one.
    """
    now_us = clock_now_us() if now_us is None else now_us
    latest = conn.execute(text(f"SELECT MAX(ts_us) FROM public.{PARENT}")).scalar()
    conn.execute(text(f"CREATE SCHEMA IF NOT EXISTS {SCHEMA}"))
    if latest is None:  # nothing to keep: the daily partitions start today
        _partitioned_like(conn, f"public.{PARENT}", drop=True)
        conn.execute(text(f"CREATE TABLE {SCHEMA}.{DEFAULT} PARTITION OF public.{PARENT} DEFAULT"))
        ensure_partitions(conn, now_us)
        return
    cutover = floor_to(max(now_us, latest), DAY_US) + DAY_US
    conn.execute(text(f"ALTER TABLE public.{PARENT} RENAME TO {LEGACY}"))
    conn.execute(text(f"ALTER TABLE public.{LEGACY} SET SCHEMA {SCHEMA}"))
    legacy = f"{SCHEMA}.{LEGACY}"
    conn.execute(text(f"ALTER TABLE {legacy} ADD CONSTRAINT {LEGACY}_range "
                      f"CHECK (ts_us < {cutover})"))
    _partitioned_like(conn, legacy, drop=False)
    conn.execute(text(f"ALTER TABLE public.{PARENT} ATTACH PARTITION {legacy} "
                      f"FOR VALUES FROM (MINVALUE) TO ({cutover})"))
    conn.execute(text(f"ALTER TABLE {legacy} DROP CONSTRAINT {LEGACY}_range"))
    conn.execute(text(f"CREATE TABLE {SCHEMA}.{DEFAULT} PARTITION OF public.{PARENT} DEFAULT"))
    ensure_partitions(conn, now_us)


def _partitioned_like(conn: Connection, model: str, *, drop: bool) -> None:
    """Create the partitioned ``readings`` with the columns of ``model`` (dropped after)."""
    name = f"public.{PARENT}"
    if drop:
        conn.execute(text(f"ALTER TABLE {name} RENAME TO {PARENT}_old"))
        model = f"public.{PARENT}_old"
    conn.execute(text(f"CREATE TABLE {name} (LIKE {model} INCLUDING DEFAULTS "
                      "INCLUDING STORAGE) PARTITION BY RANGE (ts_us)"))
    if drop:
        conn.execute(text(f"DROP TABLE {model}"))
    conn.execute(text(f"ALTER TABLE {name} ADD CONSTRAINT pk_readings "
                      "PRIMARY KEY (feeder_id, channel, ts_us)"))


def unpartition_readings(conn: Connection) -> None:
    """Migration 0006's downgrade: one plain ``readings`` table again (this one rewrites)."""
    conn.execute(text(f"CREATE TABLE public.{PARENT}_plain (LIKE public.{PARENT} "
                      "INCLUDING DEFAULTS INCLUDING STORAGE)"))
    conn.execute(text(f"INSERT INTO public.{PARENT}_plain SELECT * FROM public.{PARENT}"))
    conn.execute(text(f"DROP TABLE public.{PARENT}"))
    conn.execute(text(f"ALTER TABLE public.{PARENT}_plain RENAME TO {PARENT}"))
    conn.execute(text(f"ALTER TABLE public.{PARENT} ADD CONSTRAINT pk_readings "
                      "PRIMARY KEY (feeder_id, channel, ts_us)"))
    conn.execute(text(f"DROP SCHEMA {SCHEMA} CASCADE"))
