"""Reading channels (the unit is part of the name) and reading sources, with their codes."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime


@dataclass(frozen=True, slots=True)
class Channel:
    """A measured quantity: its stored code and the physical range a reading must lie in."""

    name: str
    code: int
    low: float
    high: float
    description: str


CHANNELS: tuple[Channel, ...] = (
    Channel("screw_torque_nm", 1, -1e5, 1e6, "Torque at the screw shaft [N·m]"),
    Channel("motor_torque_pct", 2, -400.0, 400.0,
            "Motor torque in percent of the motor's rated torque [%]; stored, and converted "
            "to screw_torque_nm through the feeder's drive"),
    Channel("reactor_pressure_pa", 3, -101_325.0, 1e8, "Reactor (back)pressure, gauge [Pa]"),
    Channel("screw_speed_rad_s", 4, -1000.0, 1000.0, "Screw speed [rad/s]"),
    Channel("motor_current_a", 5, 0.0, 1e5, "Motor current [A]"),
    Channel("plug_pressure_pa", 6, -101_325.0, 1e9, "Measured plug pressure [Pa]"),
)
BY_NAME = {c.name: c for c in CHANNELS}
BY_CODE = {c.code: c for c in CHANNELS}

SOURCES: tuple[str, ...] = ("http", "can", "replay", "simulator", "drive")
"""Where a reading came from; ``drive`` marks screw torque derived from motor torque"""
SOURCE_CODE = {name: i for i, name in enumerate(SOURCES)}

EARLIEST = datetime(2000, 1, 1, tzinfo=UTC)
"""Readings before this are refused as clock errors"""


EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def to_us(moment: datetime) -> int:
    """Microseconds since the Unix epoch (UTC) of a timezone-aware datetime."""
    delta = moment - EPOCH
    return (delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds


def from_us(ts_us: int) -> datetime:
    """The UTC datetime of microseconds since the epoch."""
    return datetime.fromtimestamp(ts_us // 1_000_000, UTC).replace(microsecond=ts_us % 1_000_000)


def iso_z(ts_us: int) -> str:
    """ISO 8601 with a ``Z``, as the journal, the webhooks and the alarm API write times."""
    return from_us(ts_us).isoformat().replace("+00:00", "Z")


def now_us() -> int:
    return to_us(datetime.now(UTC))
