"""The rollup resolutions and the tables that hold them.

Each level keeps min, max, sum and count per (feeder, channel, bucket) and is computed from the
level below it (raw → 5 s → 10 s → 1 min → 10 min → 1 h). A bucket width of the usual 1-2-5 / 15
/ 30 ladder from 5 s up is a small multiple (at most 15× below one day) of some level, so a
2,000-bucket answer reads at most a few tens of thousands of rollup rows; 1 s and 2 s buckets
come from raw rows. The finest level is 5 s, not 1 s, because a rollup row costs the ingest
about what several raw rows do: at 10 Hz a 1 s bucket holds only 10 readings, and keeping it
cost 12–16 % of SQLite's ingest and 21–26 % of PostgreSQL's for a tenfold saving on the few
windows that ask for 1–2 s buckets (docs/storage.md, "Rollups").

>>> [level.name for level in LEVELS]
['5s', '10s', '1m', '10m', '1h']
>>> floor_to(3_700_000, 1_000_000), ceil_to(3_700_000, 1_000_000)
(3000000, 4000000)
"""

from __future__ import annotations

from dataclasses import dataclass

from core.clock import US_PER_S


@dataclass(frozen=True, slots=True)
class Level:
    """One rollup resolution."""

    name: str
    """Short name, as in settings and docs (``1s``, ``1m``)"""
    width_us: int
    """Bucket width [µs]; buckets start at multiples of it since the epoch"""
    table: str
    """Table holding this level's rows"""


LEVELS: tuple[Level, ...] = (
    Level("5s", 5 * US_PER_S, "readings_5s"),
    Level("10s", 10 * US_PER_S, "readings_10s"),
    Level("1m", 60 * US_PER_S, "readings_1m"),
    Level("10m", 600 * US_PER_S, "readings_10m"),
    Level("1h", 3600 * US_PER_S, "readings_1h"),
)
RAW = "raw"
"""The name of the raw level (``readings``) in retention settings and horizons"""
LEVEL_NAMES: tuple[str, ...] = (RAW, *(level.name for level in LEVELS))
DAY_US = 86_400 * US_PER_S
"""Retention cut-offs and PostgreSQL partitions are whole UTC days [µs]"""


def floor_to(ts_us: int, width_us: int) -> int:
    """The multiple of ``width_us`` at or below ``ts_us``."""
    return ts_us - ts_us % width_us


def ceil_to(ts_us: int, width_us: int) -> int:
    """The multiple of ``width_us`` at or above ``ts_us``."""
    return -(-ts_us // width_us) * width_us
