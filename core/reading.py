"""One reading as every source produces it, before the ingest pipeline validates it."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime


@dataclass(frozen=True, slots=True)
class Reading:
    """A measurement from an adapter, an HTTP body or the simulator."""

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
