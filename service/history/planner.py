"""A bucketed query answered from the coarsest rollup that fits each piece of each bucket.

The query's buckets are [origin + k·bucket, origin + (k+1)·bucket) cut to [start, end): the
origin is ``start`` itself (buckets anchored to the window) or, for ``align="epoch"``, the
multiple of the bucket at or below ``start`` (buckets on the clock: whole minutes, hours, UTC
days), when only the first and last buckets are cut.
Every stored reading lies in one bucket of each level (5 s ⊂ 10 s ⊂ 1 min ⊂ 10 min ⊂ 1 h),
and is counted through the coarsest of those buckets that lies wholly inside one query bucket
(or through the raw row, if even its 5 s bucket straddles a query boundary). So:

- a level-L row is used when it fits in one query bucket and its parent (the level above) does
  not; the coarsest level used reads the whole window, filtered by "fits";
- a finer level is read only inside the parents that straddle a query boundary (or ``start``
  / ``end``): at most one parent per boundary, so at most ``buckets + 1`` small ranges.

When the bucket is a multiple of a level's width and the origin lies on that level's grid, every
boundary but ``start`` and ``end`` is on the grid: the answer is that level's rows plus a sliver
at each end. An unaligned grid (buckets anchored to a ``start`` off the grid) costs a few finer
rows per boundary, raw rows among them, instead of a raw scan. The answer is the
one a raw ``GROUP BY`` gives (min, max and count exactly; the sum to rounding, being added in a
different order).

Where retention removed a level (before its horizon), rows of the level above it that straddle
a query boundary are counted in the bucket holding their start: the finest history still kept.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any, Literal, get_args

from sqlalchemy import Connection, text

from service.history.levels import LEVELS, RAW, Level, floor_to

NO_HORIZON = 0
"""Horizon of a level nothing was pruned from (every stored time is after it) [µs]"""


@dataclass(frozen=True, slots=True)
class Step:
    """One query of the plan: a level (None: raw readings) read over some ranges."""

    level: Level | None
    ranges: list[tuple[int, int]]
    """Where its used rows lie (a superset is harmless: the query tests every row)"""
    parent: Level | None
    """The level above, whose rows that fit are used instead (None: the coarsest step)"""
    horizon_us: int
    """The horizon of the level below (raw's own for raw): before it, rows of a rollup level
    count by their start; raw ranges are cut to start there [µs]"""


Alignment = Literal["start", "epoch"]
"""Where buckets are anchored: at the window's start, or at multiples of the bucket since the
epoch (1970-01-01T00:00Z)"""
ALIGNMENTS: tuple[str, ...] = get_args(Alignment)


def origin_of(start_us: int, bucket_us: int, align: str = "start") -> int:
    """The first bucket's start [µs] for buckets of ``bucket_us`` anchored as ``align`` says.

    >>> origin_of(90_000_000, 60_000_000), origin_of(90_000_000, 60_000_000, "epoch")
    (90000000, 60000000)
    """
    if align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {ALIGNMENTS}, not {align!r}")
    return floor_to(start_us, bucket_us) if align == "epoch" else start_us


PROBE_ROWS = {"postgresql": 32, "sqlite": 8}
"""Rows a range scan reads in the time one more index probe takes: ranges closer than this
are read as one"""


def plan(start_us: int, end_us: int, bucket_us: int, horizons: dict[str, int],
         probe_rows: int = PROBE_ROWS["sqlite"], origin_us: int | None = None) -> list[Step]:
    """The steps answering buckets of ``bucket_us`` from ``origin_us`` (``start_us`` if None)
    over [start, end), coarsest first."""
    origin_us = _checked_origin(start_us, bucket_us, origin_us)
    # below[i]: the horizon of the level under LEVELS[i] (raw under 1 s); below[-1]: raw's own
    below = {i: horizons.get(LEVELS[i - 1].name if i else RAW, NO_HORIZON)
             for i in range(len(LEVELS))}
    below[-1] = horizons.get(RAW, NO_HORIZON)
    top = max((i for i, lv in enumerate(LEVELS)
               if lv.width_us <= bucket_us or start_us < below[i]), default=-1)
    steps = [Step(LEVELS[top], [(start_us, end_us)], None, below[top])] if top >= 0 else []
    for i in range(top - 1, -2, -1):
        level: Level | None = LEVELS[i] if i >= 0 else None
        parent = LEVELS[i + 1]
        ranges = straddling(start_us, end_us, bucket_us, parent.width_us, origin_us)
        if level is None:  # raw readings before their horizon are stragglers: cut off
            ranges = [(max(lo, below[-1]), hi) for lo, hi in ranges if hi > below[-1]]
        gap_us = probe_rows * level.width_us if level else 1  # raw: its rate is unknown
        if ranges:
            steps.append(Step(level, merged(ranges, gap_us), parent, below[i]))
    if top < 0:
        steps.append(Step(None, [(max(start_us, below[-1]), end_us)], None, below[-1]))
    return [step for step in steps if step.ranges[0][0] < step.ranges[-1][1]]


def _checked_origin(start_us: int, bucket_us: int, origin_us: int | None) -> int:
    if origin_us is None:
        return start_us
    if not 0 <= start_us - origin_us < bucket_us:
        raise ValueError(f"the origin {origin_us} must lie within one bucket at or below "
                         f"the start {start_us}")
    return origin_us


def merged(ranges: list[tuple[int, int]], gap_us: int) -> list[tuple[int, int]]:
    """Sorted ranges with those less than ``gap_us`` apart joined.

    >>> merged([(0, 2), (3, 4), (10, 12)], gap_us=2)
    [(0, 4), (10, 12)]
    """
    out = ranges[:1]
    for lo, hi in ranges[1:]:
        if lo - out[-1][1] < gap_us:
            out[-1] = (out[-1][0], hi)
        else:
            out.append((lo, hi))
    return out


def straddling(start_us: int, end_us: int, bucket_us: int, parent_us: int,
               origin_us: int | None = None) -> list[tuple[int, int]]:
    """The parent buckets (width ``parent_us``) holding a query boundary (of buckets from
    ``origin_us``, ``start_us`` if None) or the window's start or end strictly inside, cut to
    [start, end), overlaps joined.

    >>> straddling(0, 100, 30, 10)   # boundaries 30, 60, 90 are on the grid; 100 is the end
    []
    >>> straddling(5, 100, 30, 10)   # 5, 35, 65, 95 are not
    [(5, 10), (30, 40), (60, 70), (90, 100)]
    >>> straddling(5, 100, 30, 10, origin_us=0)   # 30, 60, 90 are: only the start is not
    [(5, 10)]
    """
    origin_us = _checked_origin(start_us, bucket_us, origin_us)
    if origin_us % parent_us == 0 and bucket_us % parent_us == 0:
        boundaries: range | list[int] = []
    elif bucket_us < parent_us:
        return [(start_us, end_us)]
    else:
        boundaries = range(origin_us + bucket_us, end_us, bucket_us)
    out: list[tuple[int, int]] = []
    for x in (start_us, *boundaries, end_us):
        if x % parent_us:
            lo = max(floor_to(x, parent_us), start_us)
            hi = min(lo - lo % parent_us + parent_us, end_us)
            if out and lo <= out[-1][1]:
                out[-1] = (out[-1][0], max(hi, out[-1][1]))
            else:
                out.append((lo, hi))
    return out


Aggregate = list[float]
"""[min, max, sum, count] of one query bucket"""


def bucket_aggregates(conn: Connection, feeder_id: int, channel: int, start_us: int,
                      end_us: int, bucket_us: int,
                      origin_us: int | None = None) -> dict[int, Aggregate]:
    """Query bucket index k (the bucket from ``origin_us`` + k·``bucket_us``; the origin is
    ``start_us`` if None) → [min, max, sum, count] of the readings in it and in [start, end),
    from the rollups and raw rows as planned."""
    origin_us = _checked_origin(start_us, bucket_us, origin_us)
    postgres = conn.dialect.name == "postgresql"
    if postgres:  # many ranges look costly to the planner: JIT would compile for 300 ms, and
        # it would sort the rows to group them where hashing them is 2x faster
        sort = conn.execute(text("SELECT current_setting('enable_sort'), set_config('jit', "
                                 "'off', true), set_config('enable_sort', 'off', true)")).one()[0]
    horizons: dict[str, int] = dict(conn.execute(text(
        "SELECT level, kept_from_us FROM history_horizons WHERE feeder_id = :f"),
        {"f": feeder_id}).all())
    found: dict[int, Aggregate] = {}
    cursor: Any = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
    for step in plan(start_us, end_us, bucket_us, horizons, PROBE_ROWS[conn.dialect.name],
                     origin_us):
        params = {"f": feeder_id, "c": channel, "s": start_us, "e": end_us, "b": bucket_us,
                  "o": origin_us,
                  "below": step.horizon_us, **_range_params(step.ranges, postgres)}
        # the driver's own cursor: SQLAlchemy's rows cost more than the query here
        cursor.execute(_sql(step, postgres), params)
        for k, lo, hi, total, count in cursor.fetchall():
            have = found.get(k)
            if have is None:
                found[k] = [lo, hi, total, count]
            else:
                have[0], have[1] = min(have[0], lo), max(have[1], hi)
                have[2] += total
                have[3] += count
    cursor.close()
    if postgres:
        conn.execute(text("SELECT set_config('enable_sort', :on, true)"), {"on": sort})
    return found


def _range_params(ranges: list[tuple[int, int]], postgres: bool) -> dict[str, Any]:
    bounds = {"all_lo": ranges[0][0], "all_hi": ranges[-1][1]}
    if postgres:
        return {**bounds, "lo": [lo for lo, _ in ranges], "hi": [hi for _, hi in ranges]}
    return {**bounds, "ranges": json.dumps(ranges)}


_SQL_CACHE: dict[tuple[str, str, bool], str] = {}


def _fits(t: str, width_us: int) -> str:
    """SQL: the bucket [t, t + width) lies in one query bucket inside [s, e)."""
    return (f"(({t}) - :o) / :b = (({t}) + {width_us - 1} - :o) / :b AND ({t}) >= :s AND "
            f"({t}) + {width_us} <= :e")


def _sql(step: Step, postgres: bool) -> str:
    """One step's query: per query bucket k, the aggregates of the level's rows it uses."""
    level, parent = step.level, step.parent
    key = (level.name if level else RAW, parent.name if parent else "", postgres)
    if key in _SQL_CACHE:
        return _SQL_CACHE[key]
    if level is None:
        table, rows, used = "readings", "r.ts_us AS t, r.value AS lo, r.value AS hi, " \
            "r.value AS total, 1 AS n", "TRUE"
    else:
        w = level.width_us
        table = level.table
        rows = ("r.bucket_us AS t, r.min_value AS lo, r.max_value AS hi, r.sum_value AS total, "
                "r.value_count AS n")
        used = f"(({_fits('t', w)}) OR t < :below)"
    if parent is not None:
        p = parent.width_us
        used += f" AND NOT ({_fits(f't / {p} * {p}', p)})"
    column = "ts_us" if level is None else "bucket_us"
    if postgres:  # per range one index range scan: LATERAL with OFFSET 0, which keeps the
        # planner from flattening it into a join that rescans the whole window per range; the
        # overall bounds as constants too, so only the partitions of readings they reach plan
        source = (f"unnest(CAST(:lo AS bigint[]), CAST(:hi AS bigint[])) AS q(a, z) CROSS "
                  f"JOIN LATERAL (SELECT {rows} FROM {table} r WHERE r.feeder_id = :f AND "
                  f"r.channel = :c AND r.{column} >= q.a AND r.{column} < q.z AND "
                  f"r.{column} >= :all_lo AND r.{column} < :all_hi OFFSET 0) x")
    else:  # SQLite would seek on constant bounds rather than each range's: none given
        source = (f"(SELECT {rows} FROM json_each(:ranges) AS q CROSS JOIN {table} r ON "
                  f"r.{column} >= q.value ->> 0 AND r.{column} < q.value ->> 1 WHERE "
                  f"r.feeder_id = :f AND r.channel = :c) x")
    sql = (f"SELECT (t - :o) / :b AS k, MIN(lo), MAX(hi), SUM(total), SUM(n) FROM {source} "
           f"WHERE {used} GROUP BY k")
    _SQL_CACHE[key] = re.sub(r":(\w+)", r"%(\1)s", sql) if postgres else sql
    return _SQL_CACHE[key]
