"""Exact rollups, kept in the ingest transaction: a batch of new readings adds its own
aggregates in, any other batch recomputes what it touched.

The hook (:class:`RollupHook`, registered by ``service.runtime.build_runtime``) runs after the
batch is stored. When every reading of it was new (``service.ingest.batch_all_new``: no
duplicate, re-send or conflict, the normal case), :func:`merge` groups the batch per level in
arrays and adds each bucket in: min and max of the two, sums and counts added, one upsert per
level (PostgreSQL: all five in one statement), no stored row read. Otherwise :func:`recompute`
finds the spans of time the batch touched per (feeder, channel) and recomputes, level by level,
every bucket in them from the rows now stored (raw → 5 s → 10 s → 1 min → 10 min → 1 h), each
level one ``INSERT … SELECT … GROUP BY … ON CONFLICT DO UPDATE`` (SQLite: one plain aggregate
per bucket of a short range, see :data:`BUCKETS_PER_RANGE`; PostgreSQL: grouped by hashing,
three statements for the five levels, :data:`PG_GROUPS`). Recomputing from stored rows is what
keeps a rollup exact when a batch holds duplicates or re-sent readings (the stored row wins);
adding in is exact only when the batch's rows are all new, which is when it is used. Either way
min, max and count are exact and a sum rounds as any sum of those values does.

Buckets older than a feeder's raw horizon (``history_horizons``, set by retention before it
deletes anything) are final: their raw rows are gone, so a late reading there is stored but
no longer changes them (docs/storage.md, "Late readings after retention").

On PostgreSQL two batches of one feeder could each recompute a bucket without seeing the
other's uncommitted rows, the second overwriting the first (a merge too, if a recompute
overwrote it); a transaction-level advisory lock per feeder serialises the hook (retention
takes it too before it moves a horizon).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from contextlib import closing
from functools import cache
from operator import itemgetter
from typing import Any

import numpy as np
from sqlalchemy import Connection

from core.channels import BY_CODE
from core.clock import US_PER_S
from service.history.levels import LEVELS, RAW, Level, ceil_to, floor_to
from service.ingest import BatchArrays, Reading, batch_all_new, batch_arrays

Pair = tuple[int, int]
"""(feeder_id, channel code)"""
Spans = dict[Pair, list[tuple[int, int]]]
"""Sorted, disjoint half-open time ranges [µs] per (feeder, channel)"""

ADVISORY_LOCK_CLASS = 0x504C5752
"""First key of the per-feeder advisory locks (PostgreSQL): 'PLWR'"""
DENSE_MIN_SPAN_US = 60 * US_PER_S
"""A batch spanning at most this, or at most 2 s per reading per channel, is recomputed as one
span per channel; a sparser one (late stragglers) second by second [µs]"""

Levels = tuple[Level, ...]
"""A rollup level list, finest first (the service's :data:`LEVELS`; a migration its own)"""
_COLUMNS = "feeder_id, channel, bucket_us, min_value, max_value, sum_value, value_count"
"""A rollup table's columns, in the order every upsert writes them"""
_RAW_SOURCE = ("readings", "ts_us", "MIN(s.value), MAX(s.value), SUM(s.value), COUNT(*)")
_ROLLUP_AGGREGATES = ("MIN(s.min_value), MAX(s.max_value), SUM(s.sum_value), "
                      "SUM(s.value_count)")


def _source(levels: Levels, index: int) -> tuple[str, str, str]:
    """What level ``index`` is computed from: the table below it, its time column and
    aggregates."""
    return _RAW_SOURCE if index == 0 else (levels[index - 1].table, "bucket_us",
                                           _ROLLUP_AGGREGATES)


class RollupHook:
    """Keeps the rollups of every stored batch exact (an :class:`IngestPipeline` hook): a
    batch of readings all new merges its own aggregates in (:func:`merge`), any other (a
    duplicate, re-send or conflict in it) recomputes what it touched (:func:`recompute`)."""

    def __call__(self, conn: Connection, readings: Sequence[Reading]) -> None:
        if not readings:
            return
        if batch_all_new(conn):
            merge(conn, readings)
        else:
            recompute(conn, touched_spans(readings))


Columns = tuple[Any, ...]
"""One level's aggregates, as arrays: feeder_id, channel, bucket_us, min, max, sum, count"""


def batch_aggregates(readings: Sequence[Reading], levels: Levels = LEVELS,
                     arrays: BatchArrays | None = None) -> list[Columns]:
    """Each level's min, max, sum and count of ``readings`` alone, per (feeder, channel,
    bucket), sorted by them; every level grouped from the one below, as the tables are.

    >>> from service.ingest import Reading
    >>> five_s = batch_aggregates([Reading(1, 0, 0, 2.0, 0), Reading(1, 0, 6_000_000, 5.0, 0),
    ...                            Reading(1, 0, 1_000_000, 1.0, 0)])[0]
    >>> [column.tolist() for column in five_s]
    [[1, 1], [0, 0], [0, 5000000], [1.0, 5.0], [2.0, 5.0], [3.0, 5.0], [2, 1]]
    """
    if arrays is None:
        arrays = BatchArrays.of(readings)
    feeder, channel, ts_us, value = arrays.feeder_id, arrays.channel, arrays.ts_us, arrays.value
    n = len(ts_us)
    bucket = ts_us - ts_us % levels[0].width_us
    order = np.lexsort((bucket, channel, feeder))
    feeder, channel, bucket, value = feeder[order], channel[order], bucket[order], value[order]
    ones = np.ones(n, np.int64)
    out = [_grouped(feeder, channel, bucket, value, value, value, ones)]
    for level in levels[1:]:
        f, c, b, low, high, total, count = out[-1]
        out.append(_grouped(f, c, b - b % level.width_us, low, high, total, count))
    return out


def _grouped(feeder: Any, channel: Any, bucket: Any, low: Any, high: Any, total: Any,
             count: Any) -> Columns:
    """Rows sorted by (feeder, channel, bucket) reduced to one per key."""
    new_key = np.empty(len(bucket), bool)
    new_key[0] = True
    new_key[1:] = (feeder[1:] != feeder[:-1]) | (channel[1:] != channel[:-1]) \
        | (bucket[1:] != bucket[:-1])
    starts = np.flatnonzero(new_key)
    return (feeder[starts], channel[starts], bucket[starts], np.minimum.reduceat(low, starts),
            np.maximum.reduceat(high, starts), np.add.reduceat(total, starts),
            np.add.reduceat(count, starts))


def merge(conn: Connection, readings: Sequence[Reading]) -> None:
    """Add a batch of readings that were all new to every level's buckets: min and max of the
    two, sums and counts added. Exact as a recompute is (the rows held before are what the
    bucket held; the sum rounds in another order), for a fraction of its cost: no stored row
    is read. Buckets before a feeder's raw horizon stay final, as :func:`recompute` keeps
    them; on PostgreSQL under the same per-feeder lock, so a recompute of another batch of
    the feeder never runs between."""
    per_level = batch_aggregates(readings, arrays=batch_arrays(conn, readings))
    raw: Any = conn.connection.dbapi_connection
    if conn.dialect.name == "postgresql":
        _merge_postgres(raw, per_level)
        return
    with closing(raw.cursor()) as cur:
        kept_from = _raw_horizons(cur)
        for level, columns in zip(LEVELS, per_level, strict=True):
            cur.executemany(_merge_sql(level), _rows_after(columns, kept_from))


def _rows_after(columns: Columns, kept_from: dict[int, int]) -> list[tuple[Any, ...]]:
    """The level's rows as tuples, without buckets before their feeder's raw horizon."""
    rows = list(zip(*(column.tolist() for column in columns), strict=True))
    if not kept_from:
        return rows
    return [row for row in rows if row[2] >= kept_from.get(row[0], row[2])]


@cache
def _merge_sql(level: Level) -> str:
    """SQLite: one row added into a level's bucket."""
    return (f"INSERT INTO {level.table} ({_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?)"
            + _MERGE_CONFLICT.format(t=level.table))


_MERGE_CONFLICT = (" ON CONFLICT (feeder_id, channel, bucket_us) DO UPDATE SET min_value = "
                   "min({t}.min_value, excluded.min_value), max_value = max({t}.max_value, "
                   "excluded.max_value), sum_value = {t}.sum_value + excluded.sum_value, "
                   "value_count = {t}.value_count + excluded.value_count")


def _merge_postgres(raw: Any, per_level: list[Columns]) -> None:
    """One call of ``plugwatch_merge_rollups`` (migration 0009): the feeders' locks, then every
    level's rows in one statement, the levels told apart by an index per row."""
    level_of = np.concatenate([np.full(len(columns[0]), i) for i, columns in
                               enumerate(per_level)])
    arrays = [level_of, *(np.concatenate([columns[k] for columns in per_level])
                          for k in range(len(per_level[0])))]
    feeders = sorted(set(per_level[-1][0].tolist()))
    with closing(raw.cursor()) as cur:
        cur.execute(_MERGE_CALL, [_array_literal(feeders),
                                  *(_array_literal(array.tolist()) for array in arrays)],
                    prepare=True)


_MERGE_CALL = ("SELECT plugwatch_merge_rollups(%s::integer[], %s::smallint[], %s::integer[], "
               "%s::smallint[], %s::bigint[], %s::float8[], %s::float8[], %s::float8[], "
               "%s::integer[])")


def _array_literal(values: list[Any]) -> str:
    """A PostgreSQL array literal of numbers, made at C speed (the driver dumps an array
    element by element in Python). ``repr`` of a float is the shortest text that reads back
    as the same double, so no value changes on the way.

    >>> _array_literal([1, 2]), _array_literal([0.1, 1e300])
    ('{1,2}', '{0.1,1e+300}')
    """
    return "{" + ",".join(map(repr, values)) + "}"


def touched_spans(readings: Sequence[Reading]) -> Spans:
    """The time each (feeder, channel) of a batch covers, as few ranges as stay cheap.

    A dense batch (the normal case: consecutive readings of a few channels) becomes one range
    per channel found with C-speed builtins; a sparse one is split into the seconds it hit.
    """
    times = list(map(itemgetter(2), readings))
    lo, hi = min(times), max(times) + 1
    pairs = set(map(itemgetter(0, 1), readings))
    if hi - lo <= max(DENSE_MIN_SPAN_US, 2 * US_PER_S * len(readings) // len(pairs)):
        return {pair: [(lo, hi)] for pair in pairs}
    seconds: dict[Pair, set[int]] = defaultdict(set)
    for r in readings:
        seconds[(r.feeder_id, r.channel)].add(r.ts_us // US_PER_S)
    return {pair: merged((s * US_PER_S, (s + 1) * US_PER_S) for s in sorted(found))
            for pair, found in seconds.items()}


def merged(ranges: Iterable[tuple[int, int]]) -> list[tuple[int, int]]:
    """Sorted half-open ranges with overlapping or touching ones joined.

    >>> merged([(0, 2), (2, 3), (5, 6), (5, 8)])
    [(0, 3), (5, 8)]
    """
    out: list[tuple[int, int]] = []
    for lo, hi in ranges:
        if out and lo <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], hi))
        else:
            out.append((lo, hi))
    return out


def widened(spans: Spans, width_us: int) -> Spans:
    """Every range grown to whole buckets of ``width_us``, overlaps joined."""
    return {pair: merged((floor_to(lo, width_us), ceil_to(hi, width_us)) for lo, hi in ranges)
            for pair, ranges in spans.items()}


def clipped(spans: Spans, kept_from_us: dict[int, int]) -> Spans:
    """Spans without the time before each feeder's raw horizon (final buckets)."""
    out: Spans = {}
    for (feeder, channel), ranges in spans.items():
        start = kept_from_us.get(feeder)
        kept = ranges if start is None else [(max(lo, start), hi) for lo, hi in ranges
                                              if hi > start]
        if kept:
            out[(feeder, channel)] = kept
    return out


def recompute(conn: Connection, spans: Spans, levels: Levels = LEVELS) -> None:
    """Recompute every rollup bucket overlapping ``spans`` from the rows stored now."""
    raw: Any = conn.connection.dbapi_connection
    if conn.dialect.name == "postgresql":
        _recompute_postgres(raw, spans, levels)
        return
    with closing(raw.cursor()) as cur:
        per_level = _per_level(clipped(spans, _raw_horizons(cur)), levels)
        for index, level_spans in enumerate(per_level):
            buckets, long = _split(levels[index], level_spans)
            if buckets:
                cur.executemany(_bucket_sql(levels, index), buckets)
            if long:
                cur.executemany(_upsert_sql(levels, index, postgres=False), long)


def _raw_horizons(cur: Any) -> dict[int, int]:
    """SQLite: each feeder's raw horizon, where one was set (feeder → kept_from_us [µs])."""
    cur.execute("SELECT feeder_id, kept_from_us FROM history_horizons WHERE level = ?", (RAW,))
    return dict(cur.fetchall())


def _per_level(spans: Spans, levels: Levels) -> list[Spans]:
    """Each level's spans: the (clipped) batch spans grown to its buckets (none: nothing)."""
    per_level = []
    for level in levels:
        spans = widened(spans, level.width_us)
        per_level.append(spans)
    return per_level if spans else []


PG_GROUPS = ((0,), (1, 2), (3, 4))
"""PostgreSQL: the levels recomputed by one statement each (one ``INSERT`` per level in a
``WITH``), every level of a group from the finest level of the group before it (the first from
raw rows): 10 s and 1 min from 5 s, 10 min and 1 h from 1 min. A statement's fixed cost (parse,
executor start, the upsert's triggers) is most of what a small batch's buckets cost"""


def _recompute_postgres(raw: Any, spans: Spans, levels: Levels) -> None:
    feeders = sorted({feeder for feeder, _ in spans})
    with closing(raw.cursor()) as settings, closing(raw.cursor()) as horizons:
        with raw.pipeline():  # lock the feeders (in order), then read their horizons; no JIT:
            # the estimates of many ranges can cross its threshold (300 ms of compiling)
            settings.execute("SELECT current_setting('enable_sort'), current_setting("
                             "'plan_cache_mode'), set_config('jit', 'off', true), "
                             "pg_advisory_xact_lock(%s, f) FROM unnest(%s::integer[]) AS f",
                             (ADVISORY_LOCK_CLASS, feeders))
            horizons.execute("SELECT feeder_id, kept_from_us FROM history_horizons WHERE "
                             "level = %s", (RAW,))
        sort, plans = settings.fetchall()[0][:2]
        per_level = _per_level(clipped(spans, dict(horizons.fetchall())), levels)
        if not per_level:
            return
        from_raw, *from_rollups = PG_GROUPS
        with raw.pipeline():
            # grouped by hashing, not sorting (a batch's rows come sorted per channel, not by
            # bucket); over raw readings a custom plan, which prunes readings' partitions
            # before locking them
            settings.execute("SELECT set_config('enable_sort', 'off', true)")
            settings.execute(_group_sql(levels, from_raw), _group_params(per_level, from_raw))
            # over the rollup tables a generic plan, prepared: planning these costs as much as
            # running them for a small batch, and no value changes it
            settings.execute("SELECT set_config('plan_cache_mode', 'force_generic_plan', true)")
            for group in from_rollups:
                settings.execute(_group_sql(levels, group), _group_params(per_level, group),
                                 prepare=True)
            settings.execute("SELECT set_config('enable_sort', %s, true), set_config("
                             "'plan_cache_mode', %s, true)", (sort, plans))


def _group_params(per_level: list[Spans], group: tuple[int, ...]) -> dict[str, Any]:
    """PostgreSQL: the arrays of every level of a :data:`PG_GROUPS` statement."""
    params: dict[str, Any] = {}
    for index in group:
        params.update(_array_params(_ranges(per_level[index]), index))
    return params


Range = tuple[int, int, int, int]
"""(feeder_id, channel, lo, hi) [µs]"""


def _ranges(spans: Spans) -> list[Range]:
    return [(f, c, lo, hi) for (f, c), found in spans.items() for lo, hi in found]


def _split(level: Level, spans: Spans) -> tuple[list[tuple[int, int, int]], list[Range]]:
    """SQLite: the level's buckets (feeder, channel, start) of the ranges short enough to be
    recomputed bucket by bucket, and the longer ranges."""
    width, ranges = level.width_us, _ranges(spans)
    short = [r for r in ranges if r[3] - r[2] <= BUCKETS_PER_RANGE * width]
    return ([(f, c, b) for f, c, lo, hi in short for b in range(lo, hi, width)],
            [r for r in ranges if r[3] - r[2] > BUCKETS_PER_RANGE * width])


def _array_params(rows: list[Range], index: int) -> dict[str, Any]:
    """PostgreSQL: level ``index``'s ranges as arrays, and their overall bounds."""
    feeders, channels, los, his = (list(column) for column in zip(*rows, strict=True))
    return {f"f{index}": feeders, f"c{index}": channels, f"lo{index}": los,
            f"hi{index}": his, f"all_lo{index}": min(los), f"all_hi{index}": max(his)}


BUCKETS_PER_RANGE = 4096
"""SQLite recomputes a range of at most this many buckets bucket by bucket: one plain
aggregate over an index range each, where a ``GROUP BY`` of the range sorts every row it reads
through a temporary B-tree (1.3–3× the time for a batch's buckets); longer ranges (the rebuild's
days of 5 s buckets) keep the ``GROUP BY``. A batch's range spans at most 60 s or 2 s per
reading of its channel (:func:`touched_spans`), so none is mostly seeks into empty buckets"""


@cache
def _bucket_sql(levels: Levels, index: int) -> str:
    """SQLite: level ``index``'s upsert of one bucket (feeder, channel, start) from the level
    below, a plain aggregate over one index range (no row: no bucket). (PostgreSQL's hash
    aggregate does not sort, and one bucket per row planned no faster there.)"""
    level = levels[index]
    source, column, aggregates = _source(levels, index)
    return (f"INSERT INTO {level.table} ({_COLUMNS}) SELECT ?1, ?2, ?3, {aggregates} FROM "
            f"{source} s WHERE "
            f"s.feeder_id = ?1 AND s.channel = ?2 AND s.{column} >= ?3 AND s.{column} < ?3 + "
            f"{level.width_us} HAVING COUNT(*) > 0{_ON_CONFLICT}")


_ON_CONFLICT = (" ON CONFLICT (feeder_id, channel, bucket_us) DO UPDATE SET min_value = "
                "excluded.min_value, max_value = excluded.max_value, sum_value = "
                "excluded.sum_value, value_count = excluded.value_count")


@cache
def _upsert_sql(levels: Levels, index: int, *, postgres: bool, source: int | None = None) -> str:
    """Level ``index``'s upsert over (feeder, channel, range) rows, from the level ``source``
    (default: the one below; -1: raw readings).

    PostgreSQL takes the ranges as arrays named after the level (several levels can share a
    statement) and gets the overall bounds as constants too, so only the partitions of
    ``readings`` they reach are planned.
    """
    level = levels[index]
    table, column, aggregates = _source(levels, index if source is None else source + 1)
    select = (f"SELECT s.feeder_id, s.channel, s.{column} / {level.width_us} * "
              f"{level.width_us}, {aggregates} FROM ")
    if postgres:  # one index range scan per range (LATERAL, OFFSET 0: never flattened)
        i = index
        select += (f"unnest(%(f{i})s::integer[], %(c{i})s::smallint[], %(lo{i})s::bigint[], "
                   f"%(hi{i})s::bigint[]) AS q(f, c, lo, hi) CROSS JOIN LATERAL (SELECT * "
                   f"FROM {table} x WHERE x.feeder_id = q.f AND x.channel = q.c AND "
                   f"x.{column} >= q.lo AND x.{column} < q.hi AND x.{column} >= "
                   f"%(all_lo{i})s AND x.{column} < %(all_hi{i})s OFFSET 0) s")
    else:
        select += (f"{table} s WHERE s.feeder_id = ? AND s.channel = ? AND "
                   f"s.{column} >= ? AND s.{column} < ?")
    return f"INSERT INTO {level.table} ({_COLUMNS}) {select} GROUP BY 1, 2, 3{_ON_CONFLICT}"


@cache
def _group_sql(levels: Levels, group: tuple[int, ...]) -> str:
    """PostgreSQL: one statement upserting every level of ``group`` (:data:`PG_GROUPS`)."""
    source = group[0] - 1  # the last level of the group before (-1: raw readings)
    upserts = [_upsert_sql(levels, index, postgres=True, source=source) for index in group]
    if len(upserts) == 1:
        return upserts[0]
    return ("WITH " + ", ".join(f"l{index} AS ({sql})" for index, sql in
                                zip(group[:-1], upserts[:-1], strict=True)) + " " + upserts[-1])


REBUILD_CHUNK_US = 86_400 * US_PER_S
"""The rebuild recomputes a day of one channel per statement, so none sorts the whole table"""


def rebuild(conn: Connection, feeder_ids: Iterable[int] | None = None,
            levels: Levels = LEVELS) -> None:
    """Recompute every rollup from the stored readings, a day of one channel at a time (the
    migration's backfill; the benchmark's bulk load)."""
    raw: Any = conn.connection.dbapi_connection
    param = "%s" if conn.dialect.name == "postgresql" else "?"
    with closing(raw.cursor()) as cur:
        cur.execute("SELECT id FROM feeders ORDER BY id")
        known = [row[0] for row in cur.fetchall()]
        wanted = known if feeder_ids is None else sorted(set(feeder_ids) & set(known))
        extents = []
        for feeder in wanted:
            for channel in BY_CODE:
                cur.execute(f"SELECT MIN(ts_us), MAX(ts_us) FROM readings WHERE feeder_id = "
                            f"{param} AND channel = {param}", (feeder, channel))
                lo, hi = cur.fetchone()
                if lo is not None:
                    extents.append((feeder, channel, lo, hi))
    for feeder, channel, lo, hi in extents:
        for start in range(floor_to(lo, REBUILD_CHUNK_US), hi + 1, REBUILD_CHUNK_US):
            recompute(conn, {(feeder, channel): [(start, start + REBUILD_CHUNK_US)]}, levels)
