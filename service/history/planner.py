"""A bucketed query answered from the coarsest rollup that fits each piece of each bucket.

The query's buckets are [start + k·bucket, start + (k+1)·bucket), the last one cut at ``end``.
Every stored reading lies in one bucket of each level (1 s ⊂ 10 s ⊂ 1 min ⊂ 10 min ⊂ 1 h),
and is counted through the coarsest of those buckets that lies wholly inside one query bucket
(or through the raw row, if even its 1 s bucket straddles a query boundary). So:

- a level-L row is used when it fits in one query bucket and its parent (the level above) does
  not; the coarsest level used reads the whole window, filtered by "fits";
- a finer level is read only inside the parents that straddle a query boundary (or ``start``
  / ``end``): at most one parent per boundary, so at most ``buckets + 1`` small ranges.

When the bucket is a multiple of a level's width and ``start`` lies on that level's grid, every
boundary but ``end`` is on the grid: the answer is that level's rows plus a sliver at ``end``.
An unaligned grid costs a few finer rows per boundary instead of a raw scan. The answer is the
one a raw ``GROUP BY`` gives (min, max and count exactly; the sum to rounding, being added in a
different order).

Where retention removed a level (before its horizon), rows of the level above it that straddle
a query boundary are counted in the bucket holding their start: the finest history still kept.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, text

from service.history.levels import LEVELS, RAW, Level, floor_to

NO_HORIZON = 0
"""Horizon of a level nothing was pruned from (every stored time is after it) [µs]"""


@dataclass(frozen=True, slots=True)
class Step:
    """One query of the plan: a level (None: raw readings) read over some ranges."""

    level: Level | None
    ranges: list[tuple[int, int]]
    horizon_us: int
    """The horizon of the level below (raw's own for raw): before it, rows of a rollup level
    count by their start; raw ranges are cut to start there [µs]"""


def plan(start_us: int, end_us: int, bucket_us: int,
         horizons: dict[str, int]) -> list[Step]:
    """The steps answering buckets of ``bucket_us`` over [start, end), coarsest first."""
    # below[i]: the horizon of the level under LEVELS[i] (raw under 1 s); below[-1]: raw's own
    below = {i: horizons.get(LEVELS[i - 1].name if i else RAW, NO_HORIZON)
             for i in range(len(LEVELS))}
    below[-1] = horizons.get(RAW, NO_HORIZON)
    top = -1
    for i, level in enumerate(LEVELS):
        if level.width_us <= bucket_us or start_us < below[i]:
            top = i
    steps = [Step(LEVELS[top], [(start_us, end_us)], below[top])] if top >= 0 else []
    for i in range(top - 1, -1, -1):
        ranges = straddling(start_us, end_us, bucket_us, LEVELS[i + 1].width_us)
        if ranges:
            steps.append(Step(LEVELS[i], ranges, below[i]))
    # raw readings before their horizon are stragglers the rollups leave out: cut them off
    raw = straddling(start_us, end_us, bucket_us, LEVELS[0].width_us) if top >= 0 else [
        (start_us, end_us)]
    raw = [(max(lo, below[-1]), hi) for lo, hi in raw if hi > below[-1]]
    if raw:
        steps.append(Step(None, raw, below[-1]))
    return steps


def straddling(start_us: int, end_us: int, bucket_us: int,
               parent_us: int) -> list[tuple[int, int]]:
    """The parent buckets (width ``parent_us``) holding a query boundary strictly inside,
    cut to [start, end), overlaps joined.

    >>> straddling(0, 100, 30, 10)   # boundaries 30, 60, 90 are on the grid; 100 is the end
    []
    >>> straddling(5, 100, 30, 10)   # 5, 35, 65, 95 are not
    [(5, 10), (30, 40), (60, 70), (90, 100)]
    """
    if start_us % parent_us == 0 and bucket_us % parent_us == 0:
        boundaries: range | list[int] = []
    elif bucket_us < parent_us:
        return [(start_us, end_us)]
    else:
        boundaries = range(start_us, end_us, bucket_us)
    out: list[tuple[int, int]] = []
    for x in (*boundaries, end_us):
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
                      end_us: int, bucket_us: int) -> dict[int, Aggregate]:
    """Query bucket index → [min, max, sum, count], from the rollups and raw rows as planned."""
    horizons: dict[str, int] = dict(conn.execute(text(
        "SELECT level, kept_from_us FROM history_horizons WHERE feeder_id = :f"),
        {"f": feeder_id}).all())
    found: dict[int, Aggregate] = {}
    postgres = conn.dialect.name == "postgresql"
    for step in plan(start_us, end_us, bucket_us, horizons):
        params = {"f": feeder_id, "c": channel, "s": start_us, "e": end_us, "b": bucket_us,
                  "below": step.horizon_us, **_range_params(step.ranges, postgres)}
        for k, lo, hi, total, count in conn.execute(text(_sql(step.level, postgres)),
                                                    params).all():
            have = found.get(k)
            if have is None:
                found[k] = [lo, hi, total, count]
            else:
                have[0], have[1] = min(have[0], lo), max(have[1], hi)
                have[2] += total
                have[3] += count
    return found


def _range_params(ranges: list[tuple[int, int]], postgres: bool) -> dict[str, Any]:
    bounds = {"all_lo": ranges[0][0], "all_hi": ranges[-1][1]}
    if postgres:
        return {**bounds, "lo": [lo for lo, _ in ranges], "hi": [hi for _, hi in ranges]}
    return {**bounds, "ranges": json.dumps(ranges)}


_SQL_CACHE: dict[tuple[str, bool], str] = {}


def _sql(level: Level | None, postgres: bool) -> str:
    """One step's query: per query bucket k, the aggregates of the level's rows it uses."""
    name = level.name if level else RAW
    if (name, postgres) in _SQL_CACHE:
        return _SQL_CACHE[(name, postgres)]
    if level is None:
        table, column = "readings", "ts_us"
        aggregates = "MIN(r.value), MAX(r.value), SUM(r.value), COUNT(*)"
        used = "TRUE"
    else:
        table, column = level.table, "bucket_us"
        aggregates = ("MIN(r.min_value), MAX(r.max_value), SUM(r.sum_value), "
                      "SUM(r.value_count)")
        w = level.width_us
        used = (f"(((r.{column} - :s) / :b = (r.{column} + {w - 1} - :s) / :b AND "
                f"r.{column} + {w} <= :e) OR r.{column} < :below)")
    if postgres:  # the overall bounds as constants too: only the partitions they reach plan
        ranges = ("unnest(CAST(:lo AS bigint[]), CAST(:hi AS bigint[])) AS q(lo, hi) "
                  f"JOIN {table} r ON r.{column} >= q.lo AND r.{column} < q.hi "
                  f"WHERE r.{column} >= :all_lo AND r.{column} < :all_hi AND")
    else:  # SQLite would seek on constant bounds rather than each range's: none given
        ranges = (f"json_each(:ranges) AS q CROSS JOIN {table} r ON r.{column} >= "
                  f"q.value ->> 0 AND r.{column} < q.value ->> 1 WHERE")
    _SQL_CACHE[(name, postgres)] = (
        f"SELECT (r.{column} - :s) / :b AS k, {aggregates} FROM {ranges} "
        f"r.feeder_id = :f AND r.channel = :c AND {used} GROUP BY k")
    return _SQL_CACHE[(name, postgres)]
