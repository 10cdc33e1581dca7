"""The feeder's drive: motor, gearbox, and the rated torque it can put on the screw.

>>> DEMO_DRIVE.rated_screw_torque_nm
2185.0
>>> round(DEMO_DRIVE.screw_torque_per_pct_nm, 2)
21.85
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Drive:
    """Motor and gearbox of a feeder."""

    motor_rated_torque_nm: float
    """Motor rated torque [N·m]"""
    gear_ratio: float
    """Motor turns per screw turn [-]"""
    drive_efficiency: float
    """Gearbox efficiency [-]"""
    rated_screw_speed_rad_s: float
    """Rated screw speed [rad/s]"""

    @property
    def rated_screw_torque_nm(self) -> float:
        """Screw torque at rated motor torque: rated × gear ratio × efficiency [N·m]"""
        return self.motor_rated_torque_nm * self.gear_ratio * self.drive_efficiency

    @property
    def screw_torque_per_pct_nm(self) -> float:
        """Screw torque per percent of rated motor torque [N·m/%]"""
        return self.rated_screw_torque_nm / 100.0


DEMO_DRIVE = Drive(motor_rated_torque_nm=95.0, gear_ratio=25.0, drive_efficiency=0.92,
                   rated_screw_speed_rad_s=6.0)
"""The demo feeder's drive: a 15 kW, 1500 rpm motor through a 25:1 gearbox (2185 N·m rated at
the screw)"""
DEMO_RATED_CURRENT_A = 28.0
"""Rated current of the demo drive's 15 kW, 400 V motor [A]"""
