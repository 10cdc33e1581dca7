"""Reading queries: raw, downsampled in the database, latest per channel."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import timedelta

from sqlalchemy import Connection, text
from sqlalchemy.orm import Session

from core.channels import BY_CODE, BY_NAME, SOURCES
from core.clock import from_us
from service.errors import FieldProblem, InvalidInputError
from service.feeders import get_feeder
from service.history.planner import bucket_aggregates, origin_of
from service.ingest import IngestResult
from service.schemas import (
    ConflictPublic,
    IngestPublic,
    NotDerivedPublic,
    Point,
    ReadingsPublic,
)

ITEMS_SHOWN = 10
"""Conflicts and underived readings listed in an ingest answer (all are counted)"""


@dataclass(frozen=True, slots=True)
class StoredPoint:
    ts_us: int
    value: float
    source: int


@dataclass(frozen=True, slots=True)
class BucketRow:
    start_us: int
    min: float
    max: float
    mean: float
    count: int


def raw_points(conn: Connection, feeder_id: int, channel: int, start_us: int, end_us: int,
               limit: int) -> list[StoredPoint]:
    rows = conn.execute(text(
        "SELECT ts_us, value, source FROM readings WHERE feeder_id = :f AND channel = :c "
        "AND ts_us >= :s AND ts_us < :e ORDER BY ts_us LIMIT :n"),
        {"f": feeder_id, "c": channel, "s": start_us, "e": end_us, "n": limit})
    return [StoredPoint(r.ts_us, r.value, r.source) for r in rows]


def bucketed(conn: Connection, feeder_id: int, channel: int, start_us: int, end_us: int,
             bucket_us: int, origin_us: int | None = None) -> list[BucketRow]:
    """min, max, mean and count of the readings in [start, end) per bucket of ``bucket_us``
    from ``origin_us`` (``start_us`` if None; at most one bucket before it) [µs], read from the
    coarsest rollups that fit and raw rows only where none does (service/history)."""
    origin = start_us if origin_us is None else origin_us
    found = bucket_aggregates(conn, feeder_id, channel, start_us, end_us, bucket_us, origin)
    return [BucketRow(origin + k * bucket_us, lo, hi, total / count, int(count))
            for k, (lo, hi, total, count) in sorted(found.items())]


def bucketed_from_raw(conn: Connection, feeder_id: int, channel: int, start_us: int,
                      end_us: int, bucket_us: int, origin_us: int | None = None
                      ) -> list[BucketRow]:
    """The same buckets computed from raw rows alone (the reference the rollups must match)."""
    origin = start_us if origin_us is None else origin_us
    rows = conn.execute(text(
        "SELECT (ts_us - :o) / :b AS k, MIN(value) AS lo, MAX(value) AS hi, AVG(value) AS mean, "
        "COUNT(*) AS n FROM readings WHERE feeder_id = :f AND channel = :c AND ts_us >= :s "
        "AND ts_us < :e GROUP BY k ORDER BY k"),
        {"f": feeder_id, "c": channel, "s": start_us, "e": end_us, "b": bucket_us, "o": origin})
    return [BucketRow(origin + int(r.k) * bucket_us, float(r.lo), float(r.hi), float(r.mean),
                      int(r.n)) for r in rows]


def latest_at(conn: Connection, feeder_id: int, channel: int, at_us: int) -> StoredPoint | None:
    """The last reading of a channel at or before ``at_us``."""
    row = conn.execute(text(
        "SELECT ts_us, value, source FROM readings WHERE feeder_id = :f AND channel = :c "
        "AND ts_us <= :t ORDER BY ts_us DESC LIMIT 1"),
        {"f": feeder_id, "c": channel, "t": at_us}).first()
    return StoredPoint(row.ts_us, row.value, row.source) if row else None


def latest_per_channel(conn: Connection, feeder_id: int, at_us: int) -> dict[int, StoredPoint]:
    """The last reading of every channel at or before ``at_us`` (one index probe each, in one
    statement)."""
    rows = conn.execute(LATEST_PER_CHANNEL, {"f": feeder_id, "t": at_us})
    return {int(r.channel): StoredPoint(r.ts_us, r.value, r.source) for r in rows}


LATEST_PER_CHANNEL = text(" UNION ALL ".join(
    f"SELECT * FROM (SELECT channel, ts_us, value, source FROM readings WHERE feeder_id = :f "
    f"AND channel = {code} AND ts_us <= :t ORDER BY ts_us DESC LIMIT 1) AS c{code}"
    for code in BY_CODE))


def next_after(conn: Connection, feeder_id: int, at_us: int) -> int | None:
    """The time of the first reading of any channel after ``at_us`` [µs] (one index probe
    per channel), or None."""
    times = [r.ts_us for r in conn.execute(NEXT_PER_CHANNEL, {"f": feeder_id, "t": at_us})]
    return min(times, default=None)


NEXT_PER_CHANNEL = text(" UNION ALL ".join(
    f"SELECT * FROM (SELECT ts_us FROM readings WHERE feeder_id = :f "
    f"AND channel = {code} AND ts_us > :t ORDER BY ts_us LIMIT 1) AS c{code}"
    for code in BY_CODE))


def channel_code(name: str, field: str = "query.channel") -> int:
    """The stored code of channel ``name``; a 422 naming ``field`` for an unknown one."""
    channel = BY_NAME.get(name)
    if channel is None:
        raise InvalidInputError([FieldProblem(field, f"unknown channel {name!r}; "
                                              f"known: {', '.join(BY_NAME)}")])
    return channel.code


def query_readings(session: Session, feeder_id: int, channel: str, start_us: int, end_us: int,
                   bucket_us: int | None, limit: int, align: str = "start") -> ReadingsPublic:
    """A channel's raw points over [start, end), or its buckets of ``bucket_us`` [µs] anchored
    as ``align`` says (``service.history.planner.origin_of``)."""
    get_feeder(session, feeder_id)
    code = channel_code(channel)
    conn = session.connection()
    if bucket_us is None:
        points = [Point(time=from_us(p.ts_us), value=p.value, source=SOURCES[p.source])
                  for p in raw_points(conn, feeder_id, code, start_us, end_us, limit)]
        return ReadingsPublic(feeder_id=feeder_id, channel=channel, points=points)
    origin = origin_of(start_us, bucket_us, align)
    first, width = from_us(origin), timedelta(microseconds=bucket_us)
    buckets = [{"start": first + (b.start_us - origin) // bucket_us * width, "min": b.min,
                "max": b.max, "mean": b.mean, "count": b.count}
               for b in bucketed(conn, feeder_id, code, start_us, end_us, bucket_us, origin)]
    # one validation of the whole list: thousands of buckets per answer
    return ReadingsPublic.model_validate({"feeder_id": feeder_id, "channel": channel,
                                          "buckets": buckets, "bucket_s": bucket_us / 1e6,
                                          "align": align})


def ingest_public(result: IngestResult) -> IngestPublic:
    """What the API answers for a stored batch: counts, and the first conflicts and underived
    readings by their index in the batch."""
    return IngestPublic(
        received=result.received, stored=result.stored, duplicates=result.duplicates,
        conflicts=len(result.conflicts),
        conflict_items=[ConflictPublic(
            index=c.index, field=f"body.readings[{c.index}].value", feeder_id=c.reading.feeder_id,
            channel=BY_CODE[c.reading.channel].name, time=from_us(c.reading.ts_us),
            value=c.reading.value, stored_value=c.stored_value)
            for c in result.conflicts[:ITEMS_SHOWN]],
        derived=result.derived, not_derived=len(result.not_derived),
        not_derived_items=[NotDerivedPublic(index=n.index, reason=n.reason)
                           for n in result.not_derived[:ITEMS_SHOWN]])
