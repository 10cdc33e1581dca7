"""The model chain (thesis Fig. 5.4): backpressure → plug pressure → screw pressure → torque.

:func:`evaluate` takes a :class:`Scene` and returns a :class:`~model.results.ModelResult`.
The method is chosen from the inputs: a piecewise-linear profile always has the closed form
(``closed_form``, the default); ``ode`` integrates the same equations with scipy as an
independent cross-check. Geometry-only work (the plug's Λ integrals, the flight integrals, the
profile grid) is compiled once per geometry and cached, so a feeder whose feedstock or reactor
pressure changes costs only the feedstock-dependent part.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from model.assembly import (
    Assembly,
    CompiledGeometry,
    ScrewStart,
    assemble,
    check_screw_start,
    compile_geometry,
    feedstock_terms,
    scene_warnings,
    solve,
)
from model.errors import ModelInputError, ModelWarning, WarningCode
from model.feedstock import Feedstock
from model.geometry import Geometry
from model.plug import OdeOptions, PlugKernel, solve_plug_ode
from model.results import ModelResult, PerUnitBackpressure, PlugPiece, Profile, TorqueBreakdown
from model.screw import screw_kernel_ode

__all__ = ["METHODS", "Scene", "ScrewStart", "compile_geometry", "evaluate"]

Array = npt.NDArray[np.float64]

METHODS = ("closed_form", "ode")
"""Ways to integrate the plug pressure"""
ODE_TOLERANCE_MARGIN = 100.0
"""Global-to-requested relative error an ODE run may show before it is reported [-]"""


@dataclass(frozen=True)
class Scene:
    """Everything the model needs for one prediction.

    >>> from model.demo import demo_scene
    >>> demo_scene().backpressure_pa
    273000.0
    """

    geometry: Geometry
    """Feeder geometry"""
    feedstock: Feedstock
    """Bulk material"""
    backpressure_pa: float
    """Backpressure at the plug outlet (reactor pressure), σ_zz,outlet [Pa]"""
    trailing_flight: bool = True
    """Count the trailing flight (thesis model); False gives the modified model of Fig. 7.12"""
    screw_speed_rad_s: float | None = None
    """Screw speed for the power figure [rad/s]"""
    screw_start: ScrewStart = "flight_end"
    """The screw section's P_max (Eq. 63): ``flight_end``, σ̄ at the plug inlet, as
    MODEL_NOTES.md fixes the reading (the default); or ``peak``, the largest plug pressure, as
    the thesis' §5.1 words it ("uses the peak pressure of the system"). They differ only where
    the plug pressure peaks away from the flight end (see :data:`model.assembly.SCREW_STARTS`)"""

    def __post_init__(self) -> None:
        object.__setattr__(self, "backpressure_pa",
                           _non_negative("backpressure_pa", self.backpressure_pa))
        if self.screw_speed_rad_s is not None:
            object.__setattr__(self, "screw_speed_rad_s",
                               _non_negative("screw_speed_rad_s", self.screw_speed_rad_s))
        check_screw_start(self.screw_start)


def _non_negative(field: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ModelInputError(field, f"must be a finite number, got {value!r}")
    if value < 0.0:
        raise ModelInputError(field, f"must be >= 0, got {value}")
    return float(value)


def evaluate(scene: Scene, method: str = "closed_form",
             ode: OdeOptions | None = None) -> ModelResult:
    """Evaluate the model for one scene: the batch assembly (:mod:`model.assembly`) for a batch
    of one, plus the plug pieces and the profile (both built on first use).

    ``method`` is ``closed_form`` (default: exact, fast) or ``ode`` (scipy ``solve_ivp`` with
    ``ode`` options, a cross-check). Raises :class:`~model.errors.ModelRangeError` when the
    pressure would overflow a float, :class:`~model.errors.ModelIntegrationError` when the ODE
    integrator fails.

    >>> from model.demo import demo_scene
    >>> r = evaluate(demo_scene())
    >>> r.peak_x_m == demo_scene().geometry.flight_end_m, r.torque.total_nm > r.torque.plug_nm
    (True, True)
    """
    if method not in METHODS:
        raise ModelInputError("method", f"must be one of {', '.join(METHODS)}, got {method!r}")
    compiled = compile_geometry(scene.geometry)
    fs = scene.feedstock
    if method == "closed_form":
        assembly = solve(compiled, fs.wall_friction_angle_deg, fs.internal_friction_angle_deg,
                         fs.walker_case, fs.walker_shaft, scene.backpressure_pa,
                         scene.trailing_flight, scene.screw_start)
        return _result(scene, compiled, assembly, method, None)
    options = ode or OdeOptions()
    exact = evaluate(scene)  # raises ModelRangeError before the solver can overflow
    terms = feedstock_terms(compiled.plug, fs.wall_friction_angle_deg,
                            fs.internal_friction_angle_deg, fs.walker_case, fs.walker_shaft)
    grid = compiled.profile
    solution, ln_plug = solve_plug_ode(compiled.plug, terms.a_c, float(terms.a_s), options,
                                       grid.x_m[grid.plug_index])
    assembly = assemble(terms, solution, screw_kernel_ode(scene.geometry, options),
                        scene.trailing_flight, scene.screw_start)
    return _with_tolerance_check(_result(scene, compiled, assembly, method, ln_plug), exact,
                                 options)


def _with_tolerance_check(result: ModelResult, exact: ModelResult,
                          options: OdeOptions) -> ModelResult:
    """Compare an ODE result with the closed form; warn when it misses its tolerance.

    solve_ivp controls only the local error; the global error of a well-behaved run stays
    within :data:`ODE_TOLERANCE_MARGIN` × rtol. Beyond that the run is reported, not hidden.
    """
    pairs = ((result.per_unit.peak_pressure_ratio, exact.per_unit.peak_pressure_ratio),
             (result.per_unit.torque_nm_per_pa.total_nm, exact.per_unit.torque_nm_per_pa.total_nm))
    error = max(abs(a - b) / abs(b) if b else abs(a) for a, b in pairs)
    allowed = max(ODE_TOLERANCE_MARGIN * options.rtol, 1e-13)
    if error <= allowed:
        return result
    warning = ModelWarning(WarningCode.ODE_TOLERANCE_NOT_MET, f"{options.method} at rtol "
                           f"{options.rtol:g} is {error:.3g} off the closed form (allowed "
                           f"{allowed:.3g}): the integrator did not meet its tolerance")
    found = (*result.warnings, warning)
    return dataclasses.replace(result, warnings_builder=lambda: found)


def _result(scene: Scene, compiled: CompiledGeometry, assembly: Assembly, method: str,
            ln_plug: Array | None) -> ModelResult:
    """Package the batch-of-one assembly as a :class:`ModelResult`."""
    sigma = scene.backpressure_pa
    plug = assembly.plug
    per_unit_torque = TorqueBreakdown(
        float(assembly.plug_shaft_nm_per_pa), float(assembly.screw_shaft_nm_per_pa),
        float(assembly.screw_leading_nm_per_pa), float(assembly.screw_trailing_nm_per_pa))
    torque = per_unit_torque.scaled(sigma)
    ratio_peak, ratio_fe = math.exp(plug.ln_peak), float(plug.flight_end_ratio)
    fs = scene.feedstock
    return ModelResult.assembled(
        method=method, backpressure_pa=sigma, peak_pressure_pa=sigma * ratio_peak,
        peak_x_m=float(plug.x_peak_m), flight_end_pressure_pa=sigma * ratio_fe,
        screw_start=assembly.screw_start,
        screw_start_pressure_pa=sigma * (ratio_fe if assembly.screw_start == "flight_end"
                                         else ratio_peak),
        torque=torque,
        power_w=None if scene.screw_speed_rad_s is None
        else torque.total_nm * scene.screw_speed_rad_s,
        per_unit=PerUnitBackpressure(ratio_peak, ratio_fe, per_unit_torque),
        effective_wall_friction_angle_deg=math.degrees(assembly.terms.phi_w_rad),
        psi_w=float(assembly.terms.psi),
        plug_pieces_builder=functools.partial(_plug_pieces, compiled.plug, assembly),
        profile_builder=functools.partial(_profile, compiled, assembly, ln_plug, sigma,
                                          scene.trailing_flight),
        warnings_builder=functools.partial(scene_warnings, compiled, assembly,
                                           fs.wall_friction_angle_deg,
                                           fs.internal_friction_angle_deg),
    )


def _profile(compiled: CompiledGeometry, assembly: Assembly, ln_plug: Array | None,
             sigma: float, trailing_flight: bool) -> Profile:
    """Pressure and dT/dx on the compiled grid; ``ln_plug`` (ln σ̄/σ_out at the grid's plug
    points) comes from the ODE run, or from the closed form when None."""
    grid, terms = compiled.profile, assembly.terms
    if ln_plug is None:
        ln_plug = grid.plug_ln_matrix @ terms.coefficients
    pressure_ratio = float(assembly.screw_start_ratio) * grid.screw_shape
    pressure_ratio[grid.plug_index] = np.exp(ln_plug)
    factor = grid.torque_factor_m2 if trailing_flight else grid.modified_factor_m2
    return Profile(grid.x_m, sigma * pressure_ratio,
                   sigma * float(terms.mu_w) * pressure_ratio * factor, grid.section)


def _plug_pieces(kernel: PlugKernel, assembly: Assembly) -> tuple[PlugPiece, ...]:
    """Growth at both ends of every plug piece and its pressure ratio (outlet first)."""
    terms = assembly.terms
    a_c, a_s = terms.a_c.tolist(), float(terms.a_s)
    ln = assembly.plug.ln_nodes.tolist()
    x = kernel.node_x_m.tolist()
    rc0, rs0 = kernel.case0_m.tolist(), kernel.shaft0_m.tolist()
    rc1, rs1 = kernel.case_up_m.tolist(), kernel.shaft_up_m.tolist()
    return tuple(
        PlugPiece(x_up_m=x[p + 1], x_down_m=x[p], taper_half_angle_deg=kernel.alpha_deg[p],
                  growth_down_per_m=(a_c[p] * rc0[p] + a_s * rs0[p])
                  / (rc0[p] * rc0[p] - rs0[p] * rs0[p]),
                  growth_up_per_m=(a_c[p] * rc1[p] + a_s * rs1[p])
                  / (rc1[p] * rc1[p] - rs1[p] * rs1[p]),
                  pressure_ratio=math.exp(ln[p + 1] - ln[p]))
        for p in range(kernel.count))
