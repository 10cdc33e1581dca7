"""Batch evaluation: many scenes over one geometry in a few numpy array operations.

Backpressure and feedstock properties are arrays (broadcast against each other); the geometry is
compiled once. The plug's closed form needs only products of the geometry's Λ integrals with the
feedstock coefficients, so the cost per scene is a few dozen flops
(see ``docs/benchmarks/model_bench.md``).

>>> import numpy as np
>>> from model.demo import demo_geometry
>>> b = evaluate_batch(demo_geometry(), backpressure_pa=[1e5, 2e5],
...                    wall_friction_angle_deg=21.8, internal_friction_angle_deg=50.0)
>>> bool(np.isclose(b.total_torque_nm[1], 2 * b.total_torque_nm[0], rtol=1e-14))
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from model.chain import EXTREME_GROWTH_RATIO, compile_geometry, feedstock_terms
from model.errors import ModelInputError, ModelRangeError, ModelWarning, WarningCode
from model.geometry import Geometry
from model.plug import LN_PRESSURE_LIMIT, PlugSolution, solve_plug_closed_form

Array = npt.NDArray[np.float64]


def warning_bit(code: str) -> int:
    """The bit of ``BatchResult.warning_flags`` that stands for a warning code.

    >>> warning_bit(WarningCode.WALL_FRICTION_CAPPED)
    1
    """
    return 1 << WarningCode.ALL.index(code)


@dataclass(frozen=True)
class BatchResult:
    """Results for N scenes, each field an array of shape (N,)."""

    backpressure_pa: Array
    """Backpressure at the plug outlet [Pa]"""
    peak_pressure_pa: Array
    """Largest solid pressure [Pa]"""
    peak_x_m: Array
    """Where the peak sits [m]"""
    flight_end_pressure_pa: Array
    """Pressure at the end of the flights [Pa]"""
    plug_torque_nm: Array
    """Plug-section (shaft) torque [N·m]"""
    screw_torque_nm: Array
    """Screw-section torque, all faces [N·m]"""
    warning_flags: npt.NDArray[np.int64]
    """Bitmask of warning codes per scene (see :func:`warning_bit`)"""

    @property
    def total_torque_nm(self) -> Array:
        """Total torque [N·m]"""
        return self.plug_torque_nm + self.screw_torque_nm

    def has_warning(self, code: str) -> npt.NDArray[np.bool_]:
        """Which scenes carry the warning ``code``."""
        flagged: npt.NDArray[np.bool_] = (self.warning_flags & warning_bit(code)) != 0
        return flagged


def evaluate_batch(
    geometry: Geometry,
    backpressure_pa: npt.ArrayLike,
    wall_friction_angle_deg: npt.ArrayLike,
    internal_friction_angle_deg: npt.ArrayLike,
    walker_case: npt.ArrayLike = 1.0,
    walker_shaft: npt.ArrayLike = 1.0,
    trailing_flight: bool = True,
) -> BatchResult:
    """Evaluate the closed-form model for arrays of backpressures [Pa] and feedstock properties
    (friction angles [deg], Walker factors [-]) over one geometry.

    Inputs broadcast to a common 1-D shape. A bad element raises
    :class:`~model.errors.ModelInputError` naming its index; a scene whose pressure would
    overflow raises :class:`~model.errors.ModelRangeError` naming its index.
    """
    sigma, wall, internal, dc, ds = (np.atleast_1d(np.asarray(a, dtype=float)) for a in
                                     np.broadcast_arrays(backpressure_pa, wall_friction_angle_deg,
                                                         internal_friction_angle_deg,
                                                         walker_case, walker_shaft))
    if sigma.ndim != 1:
        raise ModelInputError("backpressure_pa", f"inputs must broadcast to 1-D, got {sigma.shape}")
    _check("backpressure_pa", sigma, sigma >= 0.0, ">= 0")
    _check("wall_friction_angle_deg", wall, (wall >= 0.0) & (wall < 90.0), "in [0, 90)")
    _check("internal_friction_angle_deg", internal, (internal > 0.0) & (internal < 90.0),
           "in (0, 90)")
    _check("walker_case", dc, dc > 0.0, "> 0")
    _check("walker_shaft", ds, ds > 0.0, "> 0")
    compiled = compile_geometry(geometry)
    terms = feedstock_terms(compiled.plug, wall[:, None], internal[:, None], dc[:, None],
                            ds[:, None])
    solution = solve_plug_closed_form(compiled.plug, terms.a_c, terms.a_s)
    ln_sigma = np.log(sigma, out=np.full_like(sigma, -np.inf), where=sigma > 0.0)
    overflow = solution.ln_peak + ln_sigma > LN_PRESSURE_LIMIT
    if overflow.any():
        i = int(np.flatnonzero(overflow)[0])
        raise ModelRangeError(f"peak_pressure_pa[{i}]", f"ln(peak/backpressure) = "
                              f"{solution.ln_peak[i]:.4g}: the pressure overflows a float")
    mu = terms.mu_w[:, 0]
    ratio_fe = np.exp(solution.ln_flight_end)
    k_t = 1.0 if trailing_flight else 0.0
    screw = compiled.screw
    x_peak = solution.x_peak_m if compiled.plug.count else np.full(sigma.size,
                                                                   geometry.flight_end_m)
    return BatchResult(
        backpressure_pa=sigma,
        peak_pressure_pa=sigma * np.exp(solution.ln_peak),
        peak_x_m=x_peak,
        flight_end_pressure_pa=sigma * ratio_fe,
        plug_torque_nm=sigma * 2.0 * np.pi * mu * solution.shaft_integral_m3,
        screw_torque_nm=sigma * mu * ratio_fe * ((1.0 + k_t) * screw.leading_m3 + screw.shaft_m3),
        warning_flags=_flags(compiled.warnings, wall > internal, solution),
    )


def _check(field: str, values: Array, ok: npt.NDArray[np.bool_], rule: str) -> None:
    bad = ~(np.isfinite(values) & ok)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ModelInputError(f"{field}[{i}]", f"must be finite and {rule}, got {values[i]}")


def _flags(geometry_warnings: tuple[ModelWarning, ...], capped: npt.NDArray[np.bool_],
           solution: PlugSolution) -> npt.NDArray[np.int64]:
    ln_peak, ln_fe = solution.ln_peak, solution.ln_flight_end
    flags = np.zeros(ln_peak.size, dtype=np.int64)
    for w in geometry_warnings:
        flags |= warning_bit(w.code)
    flags |= np.where(capped, warning_bit(WarningCode.WALL_FRICTION_CAPPED), 0)
    falls = solution.falls_upstream.any(axis=1)
    flags |= np.where(falls, warning_bit(WarningCode.PRESSURE_FALLS_UPSTREAM), 0)
    if solution.ln_nodes.shape[1] > 1:
        off_end = ln_peak > ln_fe + 1e-12 * np.maximum(1.0, np.abs(ln_peak))
        flags |= np.where(off_end, warning_bit(WarningCode.PEAK_NOT_AT_FLIGHT_END), 0)
    flags |= np.where(ln_peak > math.log(EXTREME_GROWTH_RATIO),
                      warning_bit(WarningCode.EXTREME_GROWTH), 0)
    return flags
