"""Result dataclasses of the model chain; every field documents its unit."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt

from model.errors import ModelWarning

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TorqueBreakdown:
    """Screw torque by section and face [N·m] (or per unit backpressure, [N·m/Pa])."""

    plug_shaft_nm: float
    """Shaft slipping under the plug, Eqs. 66-68 [N·m]"""
    screw_shaft_nm: float
    """Shaft (root) in the flighted section, Eq. 73 shaft term [N·m]"""
    screw_leading_flight_nm: float
    """Leading (pushing) flight faces, Eq. 73 [N·m]"""
    screw_trailing_flight_nm: float
    """Trailing flight faces, Eq. 73; 0 in the modified model of Fig. 7.12 [N·m]"""

    @property
    def plug_nm(self) -> float:
        """Plug-section torque [N·m]"""
        return self.plug_shaft_nm

    @property
    def screw_nm(self) -> float:
        """Screw-section torque, all faces [N·m]"""
        return self.screw_shaft_nm + self.screw_leading_flight_nm + self.screw_trailing_flight_nm

    @property
    def total_nm(self) -> float:
        """Total screw torque (the hopper's < 5 % is taken as 0) [N·m]"""
        return self.plug_nm + self.screw_nm

    def scaled(self, factor: float) -> TorqueBreakdown:
        """Every component multiplied by ``factor``."""
        return TorqueBreakdown(self.plug_shaft_nm * factor, self.screw_shaft_nm * factor,
                               self.screw_leading_flight_nm * factor,
                               self.screw_trailing_flight_nm * factor)

    def as_dict(self) -> dict[str, float]:
        return {"plug_shaft": self.plug_shaft_nm, "screw_shaft": self.screw_shaft_nm,
                "screw_leading_flight": self.screw_leading_flight_nm,
                "screw_trailing_flight": self.screw_trailing_flight_nm}


@dataclass(frozen=True, slots=True)
class PlugPiece:
    """One linear piece of the plug and the pressure growth the model gives it."""

    x_up_m: float
    """Upstream end [m]"""
    x_down_m: float
    """Downstream end [m]"""
    taper_half_angle_deg: float
    """Case half-angle α, positive when the case converges towards the outlet [deg]"""
    growth_down_per_m: float
    """g = d ln σ̄/dz at the downstream end, Eq. 42/59 [1/m]"""
    growth_up_per_m: float
    """g at the upstream end [1/m]"""
    pressure_ratio: float
    """σ̄(upstream end) / σ̄(downstream end) [-]"""


@dataclass(frozen=True)
class Profile:
    """Axial profiles on a grid that contains every node and both section ends."""

    x_m: Array
    """Axial position from the hopper inlet [m]"""
    pressure_pa: Array
    """Solid pressure (mean axial stress, Eq. 60) [Pa]"""
    torque_per_length_nm_per_m: Array
    """dT/dx: Eq. 73 over the flights, Eq. 66 in the plug, 0 in the hopper [N·m/m]"""
    section: tuple[str, ...]
    """``hopper``, ``screw`` or ``plug`` at each grid point"""


@dataclass(frozen=True)
class PerUnitBackpressure:
    """The result divided by the backpressure: everything in the model is linear in it."""

    peak_pressure_ratio: float
    """Peak pressure / backpressure [-]"""
    flight_end_pressure_ratio: float
    """Pressure at the end of the flights / backpressure [-]"""
    torque_nm_per_pa: TorqueBreakdown
    """Torque per pascal of backpressure [N·m/Pa]"""


@dataclass(frozen=True)
class ModelResult:
    """What the model predicts for one scene."""

    method: str
    """How the plug was integrated: ``closed_form`` or ``ode``"""
    backpressure_pa: float
    """Backpressure at the plug outlet [Pa]"""
    peak_pressure_pa: float
    """Largest solid pressure anywhere along the feeder [Pa]"""
    peak_x_m: float
    """Where the peak sits [m]"""
    flight_end_pressure_pa: float
    """Pressure at the end of the flights (the plug inlet) [Pa]"""
    screw_start: str
    """Which pressure the screw section started from: ``flight_end`` (MODEL_NOTES.md, the
    default) or ``peak`` (thesis §5.1), see :data:`model.assembly.SCREW_STARTS`"""
    screw_start_pressure_pa: float
    """P_max of Eq. 63 as used: the flight-end or the peak pressure [Pa]"""
    torque: TorqueBreakdown
    """Screw torque by section and face [N·m]"""
    power_w: float | None
    """Shaft power at the given screw speed, torque × speed [W]"""
    per_unit: PerUnitBackpressure
    """The same result per unit backpressure"""
    effective_wall_friction_angle_deg: float
    """Wall friction angle used, min(φ_w, φ_i) [deg]"""
    psi_w: float
    """Wall stress ratio ψ_w, Eq. 33 [-]"""
    plug_pieces_builder: Callable[[], tuple[PlugPiece, ...]] = field(repr=False, compare=False)
    """Builds :attr:`plug_pieces` on first use"""
    profile_builder: Callable[[], Profile] = field(repr=False, compare=False)
    """Builds :attr:`profile` on first use (monitoring needs the totals far more often)"""
    warnings_builder: Callable[[], tuple[ModelWarning, ...]] = field(repr=False, compare=False)
    """Builds :attr:`warnings` on first use"""

    @classmethod
    def assembled(cls, **fields: Any) -> ModelResult:
        """``ModelResult(**fields)`` without the frozen dataclass' per-field ``__setattr__``.

        The model builds one result per evaluation, so this sits on the hot path (issue 11);
        ``__init__`` only assigns the fields, so the object is the same. Every field must be
        given.
        """
        result = cls.__new__(cls)
        result.__dict__.update(fields)
        return result

    @cached_property
    def plug_pieces(self) -> tuple[PlugPiece, ...]:
        """Growth of the pressure on each plug piece, outlet first"""
        return self.plug_pieces_builder()

    @cached_property
    def warnings(self) -> tuple[ModelWarning, ...]:
        """Conditions that limit trust in the numbers, each with a stable code"""
        return self.warnings_builder()

    @cached_property
    def profile(self) -> Profile:
        """Pressure and torque per length along x, on a grid holding every node"""
        return self.profile_builder()

    @property
    def warning_codes(self) -> tuple[str, ...]:
        return tuple(w.code for w in self.warnings)

    def as_dict(self) -> dict[str, Any]:
        """The result as JSON-ready builtins (the CLI's and the API's format)."""
        t = self.torque
        return {
            "method": self.method,
            "backpressure_pa": self.backpressure_pa,
            "peak_pressure_pa": self.peak_pressure_pa,
            "peak_x_m": self.peak_x_m,
            "flight_end_pressure_pa": self.flight_end_pressure_pa,
            "screw_start": self.screw_start,
            "screw_start_pressure_pa": self.screw_start_pressure_pa,
            "torque_nm": {"plug": t.plug_nm, "screw": t.screw_nm, "total": t.total_nm},
            "torque_breakdown_nm": t.as_dict(),
            "power_w": self.power_w,
            "per_unit_backpressure": {
                "peak_pressure_ratio": self.per_unit.peak_pressure_ratio,
                "flight_end_pressure_ratio": self.per_unit.flight_end_pressure_ratio,
                "torque_nm_per_pa": {
                    "plug": self.per_unit.torque_nm_per_pa.plug_nm,
                    "screw": self.per_unit.torque_nm_per_pa.screw_nm,
                    "total": self.per_unit.torque_nm_per_pa.total_nm,
                },
            },
            "effective_wall_friction_angle_deg": self.effective_wall_friction_angle_deg,
            "psi_w": self.psi_w,
            "plug_pieces": [
                {"x_up_m": p.x_up_m, "x_down_m": p.x_down_m,
                 "taper_half_angle_deg": p.taper_half_angle_deg,
                 "growth_down_per_m": p.growth_down_per_m, "growth_up_per_m": p.growth_up_per_m,
                 "pressure_ratio": p.pressure_ratio}
                for p in self.plug_pieces
            ],
            "profile": {
                "x_m": self.profile.x_m.tolist(),
                "pressure_pa": self.profile.pressure_pa.tolist(),
                "torque_per_length_nm_per_m": self.profile.torque_per_length_nm_per_m.tolist(),
                "section": list(self.profile.section),
            },
            "warnings": [w.as_dict() for w in self.warnings],
        }
