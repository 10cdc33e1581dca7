"""Readings out as CSV, streamed in constant memory.

Raw rows are read in pages of :data:`PAGE_ROWS` along the primary key (``ts_us > last``),
each page in its own short transaction, and the channels are merged by time; bucketed rows
are planned :data:`PAGE_BUCKETS` buckets at a time. So a month of 10 Hz is never held in
memory, and no export keeps a transaction open (which would hold back PostgreSQL's vacuum or
SQLite's checkpoints) for longer than one page.

Columns (the header row): raw ``time,channel,unit,value,source``; bucketed
``start,channel,unit,min,max,mean,count``. ``time`` / ``start`` are ISO 8601 UTC with a ``Z``,
``unit`` is the channel's unit, values are written exactly (shortest round-trip form). A
bucket's ``start`` is its grid line: the window's start and multiples of the bucket after it,
or (``align="epoch"``) multiples of the bucket since the epoch.
"""

from __future__ import annotations

import heapq
import re
from collections.abc import Iterable, Iterator
from datetime import UTC, datetime

from sqlalchemy import Engine, text
from sqlalchemy.orm import Session

from core.channels import BY_CODE, SOURCES
from service.feeders import get_feeder
from service.history.planner import bucket_aggregates, origin_of
from service.readings import channel_code

PAGE_ROWS = 5_000
"""Raw rows per channel read at a time"""
PAGE_BUCKETS = 2_000
"""Buckets per channel planned at a time"""
CHUNK_BYTES = 64 * 1024
"""Bytes of CSV handed on at a time"""
RAW_HEADER = "time,channel,unit,value,source\n"
BUCKET_HEADER = "start,channel,unit,min,max,mean,count\n"


def unit(channel: int) -> str:
    """The unit of a channel, from its description (``screw_torque_nm`` → ``N·m``)."""
    found = re.search(r"\[([^\]]+)\]", BY_CODE[channel].description)
    return found.group(1) if found else ""


def export_csv(engine: Engine, feeder_id: int, channels: Iterable[int], start_us: int,
               end_us: int, bucket_us: int | None, align: str = "start") -> Iterator[bytes]:
    """The CSV of a feeder's channels over [start, end): raw, or bucketed by ``bucket_us``
    anchored as ``align`` says (``service.history.planner.origin_of``)."""
    codes = sorted(set(channels))
    if bucket_us is None:
        lines = _raw_lines(engine, feeder_id, codes, start_us, end_us)
        header = RAW_HEADER
    else:
        origin = origin_of(start_us, bucket_us, align)
        lines = _bucket_lines(engine, feeder_id, codes, start_us, end_us, bucket_us, origin)
        header = BUCKET_HEADER
    return _chunks(header, lines)


def _chunks(header: str, lines: Iterator[str]) -> Iterator[bytes]:
    buffer, size = [header], len(header)
    for line in lines:
        buffer.append(line)
        size += len(line)
        if size >= CHUNK_BYTES:
            yield "".join(buffer).encode()
            buffer, size = [], 0
    if buffer:
        yield "".join(buffer).encode()


class _Clock:
    """ISO 8601 times of increasing µs, formatting the date part once per second."""

    def __init__(self) -> None:
        self.second = -1
        self.prefix = ""

    def iso(self, ts_us: int) -> str:
        second, micro = divmod(ts_us, 1_000_000)
        if second != self.second:
            self.second = second
            self.prefix = datetime.fromtimestamp(second, UTC).strftime("%Y-%m-%dT%H:%M:%S")
        return f"{self.prefix}.{micro:06d}Z"


def _raw_pages(engine: Engine, feeder_id: int, channel: int, start_us: int,
               end_us: int) -> Iterator[tuple[int, int, float, int]]:
    """One channel's rows in time order, a page per short transaction."""
    after = start_us - 1
    while True:
        with engine.connect() as conn:
            page = conn.execute(text(
                "SELECT ts_us, value, source FROM readings WHERE feeder_id = :f AND "
                "channel = :c AND ts_us > :after AND ts_us < :e ORDER BY ts_us LIMIT :n"),
                {"f": feeder_id, "c": channel, "after": after, "e": end_us,
                 "n": PAGE_ROWS}).all()
        for ts, value, source in page:
            yield ts, channel, value, source
        if len(page) < PAGE_ROWS:
            return
        after = page[-1][0]


def _raw_lines(engine: Engine, feeder_id: int, codes: list[int], start_us: int,
               end_us: int) -> Iterator[str]:
    clock = _Clock()
    names = {c: f"{BY_CODE[c].name},{unit(c)}" for c in codes}
    streams = [_raw_pages(engine, feeder_id, c, start_us, end_us) for c in codes]
    for ts, channel, value, source in heapq.merge(*streams):
        yield f"{clock.iso(ts)},{names[channel]},{value!r},{SOURCES[source]}\n"


def _bucket_pages(engine: Engine, feeder_id: int, channel: int, start_us: int, end_us: int,
                  bucket_us: int, origin_us: int) -> Iterator[tuple[int, int, list[float]]]:
    page_us = PAGE_BUCKETS * bucket_us
    for page_origin in range(origin_us, end_us, page_us):
        with engine.connect() as conn:
            found = bucket_aggregates(conn, feeder_id, channel, max(page_origin, start_us),
                                      min(page_origin + page_us, end_us), bucket_us,
                                      page_origin)
        for k, aggregate in sorted(found.items()):
            yield page_origin + k * bucket_us, channel, aggregate


def _bucket_lines(engine: Engine, feeder_id: int, codes: list[int], start_us: int,
                  end_us: int, bucket_us: int, origin_us: int) -> Iterator[str]:
    clock = _Clock()
    names = {c: f"{BY_CODE[c].name},{unit(c)}" for c in codes}
    streams = [_bucket_pages(engine, feeder_id, c, start_us, end_us, bucket_us, origin_us)
               for c in codes]
    for ts, channel, (lo, hi, total, count) in heapq.merge(*streams, key=lambda r: r[:2]):
        yield f"{clock.iso(ts)},{names[channel]},{lo!r},{hi!r},{total / count!r},{int(count)}\n"


def readings_export(session: Session, engine: Engine, feeder_id: int, channels: list[str],
                    start_us: int, end_us: int, bucket_us: int | None,
                    channel_field: str = "query.channel", align: str = "start"
                    ) -> Iterator[bytes]:
    """Check the feeder and channel names (every channel if none), then stream the CSV."""
    get_feeder(session, feeder_id)
    codes = [channel_code(name, f"{channel_field}[{i}]") for i, name in enumerate(channels)]
    return export_csv(engine, feeder_id, codes or list(BY_CODE), start_us, end_us, bucket_us,
                      align)
