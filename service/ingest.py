"""The one ingest pipeline every reading takes (HTTP, CAN, replay, simulator).

validate → drive conversion → bulk store → hooks (the alarm engine) — one transaction per batch:
either every reading of a batch is stored, or none is. Stored readings are never overwritten: a
re-sent reading (same feeder, channel and time) with the same value is a harmless retry, counted
as a duplicate; with another value it is a conflict, reported with the value that stands. Both
are found only when the bulk insert stored fewer rows than it was given, so a batch without
re-sends pays nothing for it.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from itertools import chain, repeat
from operator import attrgetter, itemgetter, methodcaller, sub
from typing import Any, NamedTuple, Protocol, overload

import numpy as np
import psycopg
from pydantic_core import TzInfo
from sqlalchemy import Connection, Engine, select
from sqlalchemy.orm import Session

from core.channels import (
    BY_CODE,
    BY_NAME,
    CLIENT_SOURCES,
    DRIVE_SOURCE,
    MOTOR_TORQUE,
    SCREW_TORQUE,
    SOURCE_CODE,
    SOURCES,
)
from core.clock import EARLIEST_US, EPOCH, now_us, to_us
from core.drive import Drive
from core.limits import FUTURE_TOLERANCE_S, MAX_BATCH_READINGS
from core.reading import ReadingColumns
from service.db import write_gate
from service.errors import FieldProblem, InvalidInputError
from service.feeders import drive_of
from service.tables import FeederRow

log = logging.getLogger("plugwatch.ingest")


class RawReading(Protocol):
    """What a source hands the pipeline: ``ReadingIn`` from HTTP, ``core.reading.Reading``
    from an adapter."""

    @property
    def feeder_id(self) -> int: ...
    @property
    def time(self) -> datetime: ...
    @property
    def channel(self) -> str: ...
    @property
    def value(self) -> float: ...
    @property
    def source(self) -> str: ...


class Record(NamedTuple):
    """A reading from a JSON record (:class:`Records`), seen as a :class:`RawReading`."""

    feeder_id: int
    time: datetime
    channel: str
    value: float
    source: str


class Records(Sequence[Record]):
    """A batch of validated JSON records (mappings with ``RawReading``'s keys, ``source``
    optional: ``http``), taken as they are: the pipeline's fast path reads the mappings
    themselves, so a batch costs no object per reading."""

    def __init__(self, rows: list[Mapping[str, Any]]) -> None:
        self.rows = rows

    def __len__(self) -> int:
        return len(self.rows)

    @overload
    def __getitem__(self, index: int) -> Record: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[Record]: ...

    def __getitem__(self, index: int | slice) -> Record | Sequence[Record]:
        if isinstance(index, slice):
            return Records(self.rows[index])
        row = self.rows[index]
        return Record(row["feeder_id"], row["time"], row["channel"], row["value"],
                      row.get("source", "http"))


class Reading(NamedTuple):
    """A validated reading as stored (a tuple: thousands are made per batch)."""

    feeder_id: int
    channel: int
    ts_us: int
    value: float
    source: int


Key = tuple[int, int, int]
"""(feeder_id, channel code, ts_us): what makes a reading unique"""
Held = dict[Key, tuple[float, int]]
"""What the database holds, (value, source code), for keys of a batch"""


@dataclass(frozen=True, slots=True)
class Conflict:
    """A reading not stored because its key holds another value (which stands)."""

    index: int
    reading: Reading
    stored_value: float


@dataclass(frozen=True, slots=True)
class NotDerived:
    """A motor_torque_pct reading whose screw_torque_nm was not stored, and why."""

    index: int
    reason: str


@dataclass(frozen=True, slots=True)
class IngestResult:
    received: int
    stored: int
    duplicates: int
    """Re-sends with the value already stored (harmless retries)"""
    conflicts: tuple[Conflict, ...]
    derived: int
    not_derived: tuple[NotDerived, ...]
    readings: tuple[Reading, ...]


Hook = Callable[[Connection, Sequence[Reading]], None]
"""Runs inside the batch's transaction after the readings are stored (the alarm engine)."""


class IngestPipeline:
    """Validates, converts and stores batches of readings on one engine."""

    def __init__(self, engine: Engine, *, max_batch: int = MAX_BATCH_READINGS,
                 future_tolerance_s: float = FUTURE_TOLERANCE_S) -> None:
        self.engine = engine
        self.max_batch = max_batch
        self.future_tolerance_us = int(future_tolerance_s * 1e6)
        self.hooks: list[Hook] = []
        self.after_commit: list[Callable[[Sequence[Reading]], None]] = []
        """Called with what a batch stored once its transaction has committed (the live
        event hub): never for a batch that rolled back"""
        self._postgres = engine.dialect.name == "postgresql"

    def ingest(self, items: Sequence[RawReading], field: str = "readings") -> IngestResult:
        """Store a batch atomically; raise :class:`InvalidInputError` listing every bad item."""
        if len(items) > self.max_batch:
            raise InvalidInputError([FieldProblem(field, f"at most {self.max_batch} readings "
                                                  f"per batch, got {len(items)}")])
        try:
            return self._ingest(items, field, copy_straight=self._postgres)
        except _KeyStored:  # a re-send, or another worker's batch: again, through the stage
            return self._ingest(items, field, copy_straight=False)

    def _ingest(self, items: Sequence[RawReading], field: str, *,
                copy_straight: bool) -> IngestResult:
        """:meth:`ingest` in one transaction; ``copy_straight`` (PostgreSQL): the readings
        copied straight into ``readings``, raising :class:`_KeyStored` (the transaction rolled
        back) if a key is already stored."""
        with write_gate(self.engine), self.engine.begin() as conn, \
                _shared_session(conn) as session:
            drives = self._drives(session, _feeder_ids(items))
            readings, arrays = self._validated(items, drives, field)
            motor, derived = _derive(readings, drives, arrays)
            stored, held = self._store(conn, readings, copy_straight=copy_straight)
            if not self._postgres:
                self._refuse_deleted_feeders(conn, items, drives, field)
            conflicts = _conflicts(readings, held)
            stored_derived, held_derived = (self._store(conn, derived, copy_straight=copy_straight)
                                            if derived else (0, {}))
            not_derived = _not_derived(derived, motor, held_derived)
            accepted = _accepted(readings, conflicts, derived, motor, not_derived)
            conn.info[_ALL_NEW] = stored == len(readings) and stored_derived == len(derived)
            conn.info[_HOOKED] = accepted
            if arrays is not None and accepted is readings:
                conn.info[_ARRAYS] = (accepted, arrays)
            try:
                for hook in self.hooks:
                    hook(conn, accepted)
            finally:
                for key in (_ALL_NEW, _HOOKED, _ARRAYS):
                    conn.info.pop(key, None)
        for listener in self.after_commit:
            try:
                listener(accepted)
            except Exception:  # the batch is stored and acknowledged whatever a listener does
                log.exception("after-commit listener %r failed", listener)
        return IngestResult(len(items), stored, len(items) - stored - len(conflicts),
                            tuple(conflicts), stored_derived, tuple(not_derived),
                            tuple(readings))

    def _drives(self, session: Session, feeder_ids: set[int]) -> dict[int, Drive]:
        """The batch's feeders; on PostgreSQL held ``FOR KEY SHARE`` to the commit, so
        ``delete_feeder`` (which locks the row first) waits for a batch in flight, or the batch
        for the delete and then finds no feeder: no reading or rollup outlives its feeder
        (neither keeps a foreign key). SQLite checks again once the batch holds the write lock
        (:meth:`_refuse_deleted_feeders`)."""
        query = select(FeederRow).where(FeederRow.id.in_(feeder_ids))
        if self._postgres:
            query = query.with_for_update(read=True, key_share=True)
        rows = list(session.scalars(query))
        session.info[_FEEDERS] = rows  # held: the identity map keeps only weak references
        return {row.id: drive_of(row) for row in rows}

    def _refuse_deleted_feeders(self, conn: Connection, items: Sequence[RawReading],
                                drives: dict[int, Drive], field: str) -> None:
        """SQLite: the feeders read before the batch took the write lock (its first insert)
        are all still there, or the batch is refused as naming unknown feeders (a feeder
        deleted in between; one deleted after waits for this commit, and takes the batch's
        readings with it)."""
        query = select(FeederRow.id).where(FeederRow.id.in_(list(drives)))
        kept = set(conn.execute(query).scalars())
        if len(kept) < len(drives):  # validated again without them: the diagnosis names them
            self._validate(items, {f: d for f, d in drives.items() if f in kept}, field)

    def _validate(self, items: Sequence[RawReading], drives: dict[int, Drive],
                  field: str) -> list[Reading]:
        return self._validated(items, drives, field)[0]

    def _validated(self, items: Sequence[RawReading], drives: dict[int, Drive],
                   field: str) -> tuple[list[Reading], BatchArrays | None]:
        """The batch's readings, and their arrays where the fast path made them on its way."""
        latest = now_us() + self.future_tolerance_us
        try:
            if isinstance(items, Records):
                return _all_valid_records(items.rows, drives, latest)
            if isinstance(items, ReadingColumns):
                return _all_valid_columns(items, drives, latest)
            return _all_valid(items, drives, latest), None
        except _Invalid:
            return self._diagnose(items, drives, field, latest), None

    def _diagnose(self, items: Sequence[RawReading], drives: dict[int, Drive], field: str,
                  latest: int) -> list[Reading]:
        """The slow path: find and name every problem of a batch that failed the fast one."""
        problems: list[FieldProblem] = []
        readings: list[Reading] = []
        for i, item in enumerate(items):
            path = f"{field}[{i}]"
            channel = BY_NAME.get(item.channel)
            source = SOURCE_CODE.get(item.source)
            try:
                ts = to_us(item.time)
            except (TypeError, AttributeError):
                ts = None
            value = item.value
            if item.feeder_id not in drives:
                problems.append(FieldProblem(f"{path}.feeder_id",
                                             f"unknown feeder {item.feeder_id}", i))
            if channel is None:
                problems.append(FieldProblem(f"{path}.channel", f"unknown channel "
                                             f"{item.channel!r}; known: {', '.join(BY_NAME)}", i))
            elif not (isinstance(value, int | float) and math.isfinite(value)
                      and channel.low <= value <= channel.high):
                problems.append(FieldProblem(f"{path}.value", f"{value!r} is outside "
                                             f"{channel.name}'s range {channel.low:g} to "
                                             f"{channel.high:g}", i))
            if source is None or source == DRIVE_SOURCE:
                problems.append(FieldProblem(f"{path}.source", f"unknown source "
                                             f"{item.source!r}; known: "
                                             f"{', '.join(CLIENT_SOURCES)}", i))
            if ts is None or ts < EARLIEST_US or ts > latest:
                problems.append(FieldProblem(f"{path}.time", "must be timezone-aware, after "
                                             "2000-01-01 and at most "
                                             f"{self.future_tolerance_us / 1e6:g} s ahead of "
                                             "the server clock", i))
            if not problems and channel is not None and source is not None and ts is not None:
                readings.append(Reading(item.feeder_id, channel.code, ts, float(value), source))
        if problems:
            raise InvalidInputError(problems)
        return readings

    def _store(self, conn: Connection, readings: Sequence[Reading], *,
               copy_straight: bool = False) -> tuple[int, Held]:
        """Bulk insert, ignoring keys already stored: how many rows were new and, only when
        some were not, what the database holds for the keys where it differs from the batch."""
        raw: Any = conn.connection.dbapi_connection
        rows = list(readings)
        if self._postgres:
            if copy_straight:
                return _copy_straight(raw, rows)
            return _store_staged(raw, rows)
        before = raw.total_changes
        _insert_sqlite(raw, rows)
        stored = int(raw.total_changes - before)
        return stored, _held_sqlite(raw, rows) if stored < len(rows) else {}


class _Invalid(Exception):
    pass


_SESSION = "plugwatch.batch_session"
"""``Connection.info`` key of the batch's ORM session while its hooks run"""
_FEEDERS = "plugwatch.batch_feeders"
_ALL_NEW = "plugwatch.batch_all_new"
"""``Connection.info`` key: whether the hooks' readings were all stored by this batch"""
_HOOKED = "plugwatch.batch_hooked"
"""``Connection.info`` key: the readings the hooks are handed"""
_ARRAYS = "plugwatch.batch_arrays"
"""``Connection.info`` key: (those readings, their :class:`BatchArrays`) once made"""


@contextmanager
def _shared_session(conn: Connection) -> Iterator[Session]:
    session = Session(bind=conn)
    conn.info[_SESSION] = session
    try:
        yield session
    finally:
        del conn.info[_SESSION]
        session.close()


@contextmanager
def batch_session(conn: Connection) -> Iterator[Session]:
    """The ORM session of the batch being stored on ``conn``: the pipeline's, whose identity
    map already holds the batch's feeders (a hook reads them without a query); a session of
    its own, closed afterwards, for a hook called outside the pipeline."""
    shared = conn.info.get(_SESSION)
    if shared is not None:
        yield shared
        return
    with Session(bind=conn) as session:
        yield session


@dataclass(frozen=True, slots=True)
class BatchArrays:
    """Readings as arrays (the alarm engine and the rollups each work over them).

    >>> arrays = BatchArrays.of([Reading(1, 3, 5_000_000, 2.5, 0), Reading(2, 1, 0, -1.0, 4)])
    >>> arrays.feeder_id.tolist(), arrays.channel.tolist(), arrays.ts_us.tolist()
    ([1, 2], [3, 1], [5000000, 0])
    >>> arrays.value.tolist()
    [2.5, -1.0]
    """

    feeder_id: Any
    """Feeder ids (int64)"""
    channel: Any
    """Channel codes (int64)"""
    ts_us: Any
    """Measurement times (int64) [µs since the epoch]"""
    value: Any
    """Values (float64), each in its channel's unit"""

    @classmethod
    def of(cls, readings: Sequence[Reading]) -> BatchArrays:
        n = len(readings)
        feeder_id, channel, ts_us = (np.fromiter(map(itemgetter(k), readings), np.int64, n)
                                     for k in range(3))
        return cls(feeder_id, channel, ts_us,
                   np.fromiter(map(itemgetter(3), readings), np.float64, n))


def batch_arrays(conn: Connection, readings: Sequence[Reading]) -> BatchArrays:
    """:meth:`BatchArrays.of` ``readings``; made once for all the hooks when they are what the
    pipeline hands its hooks on ``conn``."""
    held: tuple[Sequence[Reading], BatchArrays] | None = conn.info.get(_ARRAYS)
    if held is not None and held[0] is readings:
        return held[1]
    arrays = BatchArrays.of(readings)
    if conn.info.get(_HOOKED) is readings:
        conn.info[_ARRAYS] = (readings, arrays)
    return arrays


def batch_all_new(conn: Connection) -> bool:
    """Whether every reading the hooks of the batch being stored on ``conn`` see was stored by
    it, none held before (no duplicate, re-send or conflict, derived torque included): then
    what the database held for their keys before is what it holds without them. False
    outside the pipeline."""
    return bool(conn.info.get(_ALL_NEW, False))


def _derive(readings: list[Reading], drives: dict[int, Drive],
            arrays: BatchArrays | None = None) -> tuple[list[int], list[Reading]]:
    """screw_torque_nm from every motor_torque_pct reading, with the batch indices of those
    (``arrays``: the readings' own, when made)."""
    motor = (np.flatnonzero(arrays.channel == MOTOR_TORQUE.code).tolist() if arrays is not None
             else [i for i, r in enumerate(readings) if r.channel == MOTOR_TORQUE.code])
    return motor, [Reading(r.feeder_id, SCREW_TORQUE.code, r.ts_us,
                           r.value * drives[r.feeder_id].screw_torque_per_pct_nm, DRIVE_SOURCE)
                   for r in (readings[i] for i in motor)]


def _conflicts(readings: list[Reading], held: Held) -> list[Conflict]:
    """Readings whose key holds another value (only the slow path finds any: ``held`` is
    empty when every reading was new)."""
    if not held:
        return []
    return [Conflict(i, r, held[key][0]) for i, r in enumerate(readings)
            if (key := (r.feeder_id, r.channel, r.ts_us)) in held
            and held[key][0] != r.value]


def _not_derived(derived: list[Reading], motor: list[int], held: Held) -> list[NotDerived]:
    """Derived screw torque not stored: measured screw torque holds its key, or torque derived
    from another motor_torque_pct value (a conflict). A retry says nothing."""
    out = []
    for index, r in zip(motor, derived, strict=True) if held else ():
        value, source = held.get((r.feeder_id, r.channel, r.ts_us), (r.value, DRIVE_SOURCE))
        if source != DRIVE_SOURCE:
            out.append(NotDerived(index, f"screw_torque_nm measured ({SOURCES[source]}) is "
                                  "stored for this time; the measured value is kept"))
        elif value != r.value:
            out.append(NotDerived(index, "screw_torque_nm derived from another "
                                  "motor_torque_pct value is stored for this time"))
    return out


SQLITE_ROWS_PER_INSERT = 500
"""Rows one SQLite ``INSERT`` carries (2,500 parameters, under SQLite's 32,766)"""
_SQLITE_INSERT = ("INSERT INTO readings (feeder_id, channel, ts_us, value, source) VALUES {} "
                  "ON CONFLICT DO NOTHING")
_INSERT_ONE = _SQLITE_INSERT.format("(?, ?, ?, ?, ?)")
_INSERT_MANY = _SQLITE_INSERT.format(", ".join(["(?, ?, ?, ?, ?)"] * SQLITE_ROWS_PER_INSERT))


def _insert_sqlite(raw: Any, rows: list[Reading]) -> None:
    """Insert ``rows`` in their order, ignoring keys already stored (a key twice in a batch:
    the first stands), :data:`SQLITE_ROWS_PER_INSERT` to a statement and the rest through
    ``executemany``: a fifth less than ``executemany`` alone, whose per-row step through the
    driver is what a multi-row statement saves (docs/benchmarks/ingest_profile.md)."""
    whole = len(rows) - len(rows) % SQLITE_ROWS_PER_INSERT
    if whole:
        flat = list(chain.from_iterable(rows[:whole]))
        step = 5 * SQLITE_ROWS_PER_INSERT
        for start in range(0, len(flat), step):
            raw.execute(_INSERT_MANY, flat[start:start + step])
    if whole < len(rows):
        raw.executemany(_INSERT_ONE, rows[whole:])


def _held_sqlite(raw: Any, rows: list[Reading]) -> Held:
    """What SQLite holds for the batch's keys (one query; compared in Python, since a value
    passed through JSON text might not come back to the bit)."""
    keys = json.dumps([(r.feeder_id, r.channel, r.ts_us) for r in rows])
    found = raw.execute(
        "SELECT r.feeder_id, r.channel, r.ts_us, r.value, r.source FROM json_each(?) b "
        "JOIN readings r ON r.feeder_id = b.value ->> 0 AND r.channel = b.value ->> 1 "
        "AND r.ts_us = b.value ->> 2", (keys,)).fetchall()
    return {(f, c, t): (v, src) for f, c, t, v, src in found}


def _accepted(readings: list[Reading], conflicts: list[Conflict], derived: list[Reading],
              motor: list[int], not_derived: list[NotDerived]) -> list[Reading]:
    """What the hooks see: the batch as it stands in the database (no value that was not
    stored, whether sent or derived)."""
    if not conflicts and not not_derived:
        return readings + derived if derived else readings
    refused = {c.index for c in conflicts}
    underived = {n.index for n in not_derived}
    return ([r for i, r in enumerate(readings) if i not in refused]
            + [d for i, d in zip(motor, derived, strict=True) if i not in underived])


def _all_valid(items: Sequence[RawReading], drives: dict[int, Drive], latest: int) -> list[Reading]:
    """The fast path for a batch with nothing wrong (raises _Invalid at the first doubt).

    NaN fails every comparison, so the range test rejects it too.
    """
    out: list[Reading] = []
    append, channels, sources = out.append, BY_NAME, SOURCE_CODE
    try:
        for item in items:
            channel, source, moment = channels[item.channel], sources[item.source], item.time
            if source == DRIVE_SOURCE or item.feeder_id not in drives or moment.tzinfo is None:
                raise _Invalid
            delta = moment - EPOCH
            ts = (delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds
            value = float(item.value)
            if not (channel.low <= value <= channel.high and EARLIEST_US <= ts <= latest):
                raise _Invalid
            append(Reading(item.feeder_id, channel.code, ts, value, source))
    except (KeyError, TypeError, ValueError, AttributeError):
        raise _Invalid from None
    return out


def _feeder_ids(items: Sequence[RawReading]) -> set[int]:
    if isinstance(items, Records):
        return {row["feeder_id"] for row in items.rows}
    if isinstance(items, ReadingColumns):
        return set(np.unique(items.feeder_id).tolist())
    return {item.feeder_id for item in items}


def _all_valid_records(rows: list[Mapping[str, Any]], drives: dict[int, Drive],
                       latest: int) -> tuple[list[Reading], BatchArrays]:
    """:func:`_all_valid` over JSON records, column by column (the same checks; every step a
    builtin mapped over the batch, no Python code per reading), and the readings' arrays."""
    try:
        feeder_ids = list(map(_FEEDER_ID, rows))
        codes = list(map(_CODE.__getitem__, map(_CHANNEL, rows)))
        sources = list(map(SOURCE_CODE.__getitem__, map(_SOURCE, rows)))
        ts = _epoch_us(list(map(_TIME, rows)))
        values = list(map(float, map(_VALUE, rows)))
    except (KeyError, TypeError, ValueError, AttributeError):
        raise _Invalid from None
    if not rows:
        return [], BatchArrays.of([])
    if DRIVE_SOURCE in sources or not drives.keys() >= set(feeder_ids) \
            or int(ts.min()) < EARLIEST_US or int(ts.max()) > latest:
        raise _Invalid
    code, value = np.array(codes, dtype=np.int64), np.array(values, dtype=np.float64)
    if not bool(((_LOW[code] <= value) & (value <= _HIGH[code])).all()):
        raise _Invalid
    arrays = BatchArrays(np.array(feeder_ids, dtype=np.int64), code, ts, value)
    return list(map(tuple.__new__, repeat(Reading),
                    zip(feeder_ids, codes, ts.tolist(), values, sources, strict=True))), arrays


def _all_valid_columns(items: ReadingColumns, drives: dict[int, Drive],
                       latest: int) -> tuple[list[Reading], BatchArrays]:
    """:func:`_all_valid` over a batch of columns (a replay's): the same checks, over arrays;
    the times are already µs, so no ``datetime`` is taken apart. The readings' arrays too."""
    source = SOURCE_CODE.get(items.source)
    if not len(items):
        return [], BatchArrays.of([])
    feeder_ids, codes, times, values = (column.tolist() for column in (
        items.feeder_id, items.channel, items.ts_us, items.value))
    if source is None or source == DRIVE_SOURCE or not drives.keys() >= set(feeder_ids) \
            or min(times) < EARLIEST_US or max(times) > latest \
            or not set(codes) <= _CODES:
        raise _Invalid
    code = items.channel
    if not bool(((_LOW[code] <= items.value) & (items.value <= _HIGH[code])).all()):
        raise _Invalid
    arrays = BatchArrays(np.asarray(items.feeder_id, np.int64), np.asarray(code, np.int64),
                         np.asarray(items.ts_us, np.int64), np.asarray(items.value, np.float64))
    return list(map(tuple.__new__, repeat(Reading),
                    zip(feeder_ids, codes, times, values, repeat(source)))), arrays


def _epoch_us(moments: list[datetime]) -> Any:
    """Microseconds since the epoch of aware datetimes [µs], as an int64 array.

    A JSON batch's times share one fixed-offset tzinfo object (pydantic's ``TzInfo`` per
    offset): subtracting an epoch in that same tzinfo is naive arithmetic, which skips the two
    ``utcoffset`` calls each ``moment − EPOCH`` pays (a third of the cost); the offset is then
    taken off once. Anything else (mixed zones, naive, zoneinfo) takes the general path.

    >>> from datetime import datetime, timedelta, timezone
    >>> east = timezone(timedelta(hours=2))
    >>> _epoch_us([datetime(1970, 1, 1, 2, 0, 0, 1, east), datetime(2026, 1, 1, 2, tzinfo=east)])
    array([               1, 1767225600000000])
    """
    zones = set(map(_TZINFO, moments))
    if len(zones) == 1 and type(zone := zones.pop()) in _FIXED_OFFSETS:
        offset_us = zone.utcoffset(None) // _ONE_US
        local_epoch = EPOCH.replace(tzinfo=zone)
        return _whole_us(list(map(sub, moments, repeat(local_epoch)))) - offset_us
    return _whole_us(list(map(sub, moments, repeat(EPOCH))))


def _whole_us(deltas: list[timedelta]) -> Any:
    """Durations in µs, an int64 array: their days, seconds and microseconds (integers) combined
    over arrays, exactly; dividing each by a µs, as ``delta // timedelta(microseconds=1)``,
    costs three times as much."""
    n = len(deltas)
    days, seconds, micro = (np.fromiter(map(field, deltas), np.int64, n) for field in _DELTA)
    return (days * 86_400 + seconds) * 1_000_000 + micro


_DELTA = (attrgetter("days"), attrgetter("seconds"), attrgetter("microseconds"))
_TZINFO = attrgetter("tzinfo")
_FIXED_OFFSETS = (TzInfo, timezone)
"""tzinfo types whose offset is the same at every time"""
_FEEDER_ID, _CHANNEL, _TIME, _VALUE = (itemgetter(k) for k in ("feeder_id", "channel", "time",
                                                               "value"))
_SOURCE = methodcaller("get", "source", "http")
_CODE = {name: channel.code for name, channel in BY_NAME.items()}
_CODES = frozenset(BY_CODE)
_ONE_US = timedelta(microseconds=1)
_LOW = np.full(max(BY_CODE) + 1, np.nan)
_HIGH = np.full(max(BY_CODE) + 1, np.nan)
for _channel in BY_NAME.values():
    _LOW[_channel.code], _HIGH[_channel.code] = _channel.low, _channel.high


def _copy_straight(raw: Any, rows: list[Reading]) -> tuple[int, Held]:
    """COPY straight into ``readings``: a batch of new readings (the normal case) costs what
    the driver's bulk load does, in one round trip. A key already stored (a re-send, a key
    twice in the batch, or another worker's batch committing the same reading) makes it fail
    on the unique index, which aborts the transaction: :class:`_KeyStored` is raised, and the
    pipeline stores the batch again in a new one through :func:`_store_staged` (so a retry
    still counts its duplicates and stores nothing twice). A savepoint around the COPY would
    keep the transaction instead, for two round trips on every batch."""
    with raw.cursor() as cur:
        try:
            _copy_rows(cur, "readings", rows)
        except psycopg.errors.UniqueViolation:
            raise _KeyStored from None
        return len(rows), {}


class _KeyStored(Exception):
    """A key of the batch is already stored: its transaction is rolled back, to go again."""


def _copy_rows(cur: Any, table: str, rows: list[Reading]) -> None:
    """COPY in binary (the columns' own types: no number printed and parsed back)."""
    with cur.copy(f"COPY {table} (feeder_id, channel, ts_us, value, source) FROM STDIN "
                  "(FORMAT BINARY)") as copy:
        copy.set_types(_READING_TYPES)
        for row in rows:
            copy.write_row(row)


_READING_TYPES = ("int4", "int2", "int8", "float8", "int2")
"""``readings``' column types (integer, smallint, bigint, double precision, smallint)"""


def _store_staged(raw: Any, rows: list[Reading]) -> tuple[int, Held]:
    """COPY into a session-temporary staging table, then one INSERT ... ON CONFLICT DO NOTHING;
    when some rows were not new, the stored rows that differ from a staged one (a pure retry
    returns none)."""
    with raw.cursor() as cur:
        cur.execute("CREATE TEMP TABLE IF NOT EXISTS readings_stage (feeder_id integer, "
                    "channel smallint, ts_us bigint, value double precision, source smallint) "
                    "ON COMMIT DELETE ROWS")
        _copy_rows(cur, "readings_stage", rows)
        cur.execute("INSERT INTO readings SELECT feeder_id, channel, ts_us, value, source "
                    "FROM readings_stage ON CONFLICT DO NOTHING")
        stored = int(cur.rowcount)
        held: Held = {}
        if stored < len(rows):  # the batch's time bounds as constants: only the partitions
            # they reach are planned (and locked), not every day kept
            times = [row[2] for row in rows]
            cur.execute("SELECT r.feeder_id, r.channel, r.ts_us, r.value, r.source FROM "
                        "readings_stage s JOIN readings r USING (feeder_id, channel, ts_us) "
                        "WHERE r.ts_us >= %s AND r.ts_us <= %s AND (r.value <> s.value OR "
                        "r.source <> s.source)", (min(times), max(times)))
            held = {(f, c, t): (v, src) for f, c, t, v, src in cur.fetchall()}
        cur.execute("TRUNCATE readings_stage")
        return stored, held
