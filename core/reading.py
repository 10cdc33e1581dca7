"""One reading as every source produces it, before the ingest pipeline validates it."""

from __future__ import annotations

from datetime import datetime
from typing import NamedTuple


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
