"""Reading channels (the unit is part of the name) and reading sources, with their stored codes.

>>> BY_NAME["screw_torque_nm"].code
1
>>> SOURCE_CODE["can"]
1
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Channel:
    """A measured quantity: its stored code and the physical range a reading must lie in."""

    name: str
    """Channel name, the unit included (``screw_torque_nm``)"""
    code: int
    """Stored code (``readings.channel``)"""
    low: float
    """Smallest accepted value, in the channel's unit"""
    high: float
    """Largest accepted value, in the channel's unit"""
    description: str
    """What it measures, with its unit in brackets"""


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
BY_NAME: dict[str, Channel] = {c.name: c for c in CHANNELS}
BY_CODE: dict[int, Channel] = {c.code: c for c in CHANNELS}
NAMES: frozenset[str] = frozenset(BY_NAME)
"""Channel names the service accepts"""

SCREW_TORQUE = BY_NAME["screw_torque_nm"]
MOTOR_TORQUE = BY_NAME["motor_torque_pct"]
REACTOR_PRESSURE = BY_NAME["reactor_pressure_pa"]
SCREW_SPEED = BY_NAME["screw_speed_rad_s"]

SOURCES: tuple[str, ...] = ("http", "can", "replay", "simulator", "drive", "mqtt")
"""Where a reading came from; ``drive`` marks screw torque derived from motor torque. The
position is the stored code: new sources go at the end."""
SOURCE_CODE: dict[str, int] = {name: i for i, name in enumerate(SOURCES)}
DRIVE_SOURCE = SOURCE_CODE["drive"]
CLIENT_SOURCES: tuple[str, ...] = tuple(s for s in SOURCES if s != "drive")
"""Sources a client may name (``drive`` is the service's own)"""
