"""One reading as every source produces it, before the ingest pipeline validates it; and a
batch of them as columns (:class:`ReadingColumns`), which a replay's decoding process hands over.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from datetime import datetime
from operator import attrgetter
from typing import Any, NamedTuple, overload

import numpy as np

from core.channels import BY_CODE, BY_NAME, NAMES
from core.clock import from_us, to_us


class Reading(NamedTuple):
    """A measurement from an adapter, an HTTP body or the simulator (a tuple, not a frozen
    dataclass: a replay makes hundreds of thousands a second, and a tuple is made in 40 % of
    the time)."""

    feeder_id: int
    """Feeder the reading belongs to"""
    time: datetime
    """Measurement time, timezone-aware"""
    channel: str
    """Channel name, unit included (see :mod:`core.channels`)"""
    value: float
    """Value in the channel's unit"""
    source: str
    """http, can, replay or simulator"""


def all_acceptable(readings: Sequence[Reading]) -> bool:
    """Whether every reading has a known channel, a finite int or float value and a
    timezone-aware time (the adapters' checks), each a builtin mapped over the batch (no
    Python code per reading). A value of another type (a bool, a numpy float) fails here.

    >>> from datetime import UTC
    >>> good = Reading(1, datetime(2026, 1, 1, tzinfo=UTC), "screw_torque_nm", 340.0, "can")
    >>> all_acceptable([good]), all_acceptable([good, good._replace(value=True)])
    (True, False)
    """
    values = list(map(_VALUE, readings))
    return (NAMES.issuperset(map(_CHANNEL, readings))
            and _NUMBERS.issuperset(map(type, values)) and all(map(math.isfinite, values))
            and None not in map(_TZINFO, readings))


class ReadingColumns(Sequence[Reading]):
    """Readings of one source as four arrays: what a replay's decoding process sends the
    process that stores them. Cheap to send (a few array copies) and to validate (the ingest
    pipeline checks the columns, :func:`service.ingest._all_valid_columns`); read as a sequence,
    it makes each :class:`Reading` when asked, so any sink takes it.

    Only acceptable readings become columns (:meth:`of`): an int feeder id, a known channel, a
    finite int or float value, a timezone-aware time.

    >>> from datetime import UTC
    >>> batch = [Reading(1, datetime(2026, 1, 1, tzinfo=UTC), "screw_torque_nm", 340.0, "replay"),
    ...          Reading(2, datetime(2026, 1, 1, 0, 0, 1, 5, tzinfo=UTC), "plug_pressure_pa",
    ...                  2e6, "replay")]
    >>> columns = ReadingColumns.of(batch)
    >>> list(columns) == batch, columns.ts_us.tolist()
    (True, [1767225600000000, 1767225601000005])
    >>> ReadingColumns.of([batch[0]._replace(value=float("nan"))]) is None
    True
    """

    __slots__ = ("channel", "feeder_id", "source", "ts_us", "value")

    def __init__(self, feeder_id: Any, ts_us: Any, channel: Any, value: Any,
                 source: str) -> None:
        self.feeder_id = feeder_id
        """Feeder ids (int64)"""
        self.ts_us = ts_us
        """Measurement times (int64) [µs since the epoch]"""
        self.channel = channel
        """Channel codes (int64, :data:`core.channels.BY_CODE`)"""
        self.value = value
        """Values (float64), each in its channel's unit"""
        self.source = source
        """The source of every reading of the batch"""

    @classmethod
    def of(cls, readings: Sequence[Reading]) -> ReadingColumns | None:
        """The columns of ``readings`` (at least one, all of one source), or None if one of
        them is not acceptable as it stands (it then goes to the sink as a reading)."""
        feeder_ids, sources = list(map(_FEEDER, readings)), set(map(_SOURCE, readings))
        if not readings or len(sources) != 1 or not _INTS.issuperset(map(type, feeder_ids)) \
                or not all_acceptable(readings):
            return None
        n = len(readings)
        return cls(np.array(feeder_ids, np.int64),
                   np.fromiter(map(to_us, map(_TIME, readings)), np.int64, n),
                   np.array([BY_NAME[name].code for name in map(_CHANNEL, readings)], np.int64),
                   np.array(list(map(_VALUE, readings)), np.float64), sources.pop())

    @classmethod
    def joined(cls, parts: Sequence[ReadingColumns]) -> ReadingColumns:
        """One batch of ``parts`` (all of one source, or ValueError), in their order."""
        if len({p.source for p in parts}) != 1:
            raise ValueError("columns of different sources cannot be joined")
        feeder_id, ts_us, channel, value = (np.concatenate([getattr(p, name) for p in parts])
                                            for name in ("feeder_id", "ts_us", "channel",
                                                         "value"))
        return cls(feeder_id, ts_us, channel, value, parts[0].source)

    def __len__(self) -> int:
        return len(self.ts_us)

    @overload
    def __getitem__(self, index: int) -> Reading: ...
    @overload
    def __getitem__(self, index: slice) -> ReadingColumns: ...

    def __getitem__(self, index: int | slice) -> Reading | ReadingColumns:
        if isinstance(index, slice):
            return ReadingColumns(self.feeder_id[index], self.ts_us[index],
                                  self.channel[index], self.value[index], self.source)
        return Reading(int(self.feeder_id[index]), from_us(int(self.ts_us[index])),
                       BY_CODE[int(self.channel[index])].name, float(self.value[index]),
                       self.source)

    def __iter__(self) -> Iterator[Reading]:
        for feeder, ts, code, value in zip(self.feeder_id.tolist(), self.ts_us.tolist(),
                                           self.channel.tolist(), self.value.tolist(),
                                           strict=True):
            yield Reading(feeder, from_us(ts), BY_CODE[code].name, value, self.source)


_FEEDER, _TIME, _CHANNEL = attrgetter("feeder_id"), attrgetter("time"), attrgetter("channel")
_VALUE, _SOURCE, _TZINFO = attrgetter("value"), attrgetter("source"), attrgetter("time.tzinfo")
_NUMBERS = frozenset({int, float})
_INTS = frozenset({int})
