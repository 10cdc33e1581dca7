"""Time as PlugWatch stores it: integer microseconds since the Unix epoch, UTC.

>>> to_us(datetime(1970, 1, 1, 0, 0, 1, tzinfo=UTC))
1000000
>>> iso_z(1_500_000)
'1970-01-01T00:00:01.500000Z'
"""

from __future__ import annotations

from datetime import UTC, datetime

EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
EARLIEST = datetime(2000, 1, 1, tzinfo=UTC)
"""Readings before this are refused as clock errors"""
US_PER_S = 1_000_000


def to_us(moment: datetime) -> int:
    """Microseconds since the Unix epoch (UTC) of a timezone-aware datetime [µs]."""
    delta = moment - EPOCH
    return (delta.days * 86_400 + delta.seconds) * US_PER_S + delta.microseconds


def from_us(ts_us: int) -> datetime:
    """The UTC datetime of ``ts_us`` microseconds since the epoch."""
    return datetime.fromtimestamp(ts_us // US_PER_S, UTC).replace(microsecond=ts_us % US_PER_S)


def iso_z(ts_us: int) -> str:
    """ISO 8601 with a ``Z``, as the API, the journal and the webhooks write times."""
    return from_us(ts_us).isoformat().replace("+00:00", "Z")


def now_us() -> int:
    """The wall clock [µs since the epoch]."""
    return to_us(datetime.now(UTC))


EARLIEST_US = to_us(EARLIEST)
""":data:`EARLIEST` [µs]"""
