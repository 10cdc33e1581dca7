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
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from model.errors import ModelInputError, ModelRangeError, ModelWarning, WarningCode
from model.feedstock import Feedstock, mohr_angles, psi_from_mohr, taper_from_mohr
from model.geometry import (
    NARROW_ANNULUS_RATIO,
    STEEP_TAPER_DEG,
    Geometry,
)
from model.plug import (
    LN_PRESSURE_LIMIT,
    OdeOptions,
    PlugGrid,
    PlugKernel,
    PlugSolution,
    growth_coefficients,
    ln_pressure_at,
    plug_grid,
    plug_kernel,
    solve_plug_closed_form,
    solve_plug_ode,
)
from model.results import (
    ModelResult,
    PerUnitBackpressure,
    PlugPiece,
    Profile,
    TorqueBreakdown,
)
from model.screw import (
    ScrewKernel,
    flight_factors_m2,
    screw_kernel,
    screw_kernel_ode,
    screw_pressure_shape,
)

Array = npt.NDArray[np.float64]

METHODS = ("closed_form", "ode")
"""Ways to integrate the plug pressure"""
PROFILE_POINTS = 121
"""Evenly spaced profile points added to the nodes and section ends"""
ODE_TOLERANCE_MARGIN = 100.0
"""Global-to-requested relative error an ODE run may show before it is reported [-]"""
EXTREME_GROWTH_RATIO = 1e3
"""Peak/backpressure ratio above which the result carries an ``EXTREME_GROWTH`` warning [-]"""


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

    def __post_init__(self) -> None:
        object.__setattr__(self, "backpressure_pa",
                           _non_negative("backpressure_pa", self.backpressure_pa))
        if self.screw_speed_rad_s is not None:
            object.__setattr__(self, "screw_speed_rad_s",
                               _non_negative("screw_speed_rad_s", self.screw_speed_rad_s))


def _non_negative(field: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ModelInputError(field, f"must be a finite number, got {value!r}")
    if value < 0.0:
        raise ModelInputError(field, f"must be >= 0, got {value}")
    return float(value)


@dataclass(frozen=True)
class CompiledGeometry:
    """Geometry-only quantities, computed once per geometry (see :func:`compile_geometry`)."""

    geometry: Geometry
    plug: PlugKernel
    screw: ScrewKernel
    x_m: Array
    """Profile grid [m]"""
    section: tuple[str, ...]
    """Section at each grid point"""
    plug_points: npt.NDArray[np.bool_]
    screw_points: npt.NDArray[np.bool_]
    plug_index: npt.NDArray[np.intp]
    """Indices of the grid points in the plug"""
    screw_shape: Array
    """Eq. 63 pressure shape ξ² on the grid, 0 outside the flights [-]"""
    torque_factor_m2: Array
    """dT/dx per unit μ_w·P on the grid, thesis model (Eqs. 66 and 73) [m²]"""
    modified_factor_m2: Array
    """The same without the trailing flight (Fig. 7.12) [m²]"""
    plug_grid: PlugGrid
    """The grid's plug points located on their pieces"""
    warnings: tuple[ModelWarning, ...]
    """Warnings that follow from the geometry alone"""


@lru_cache(maxsize=256)
def compile_geometry(geometry: Geometry) -> CompiledGeometry:
    """Compile (and cache) the geometry-only parts of the model."""
    x0, x_end = geometry.nodes[0].x_m, geometry.outlet_m
    grid = np.union1d(np.linspace(x0, x_end, PROFILE_POINTS), geometry.breakpoints_m)
    in_plug = grid > geometry.flight_end_m
    in_screw = (grid > geometry.hopper_end_m) & ~in_plug
    section = tuple("plug" if p else "screw" if s else "hopper"
                    for p, s in zip(in_plug, in_screw, strict=True))
    leading, shaft = flight_factors_m2(geometry, grid)
    _, rs, _ = geometry.radii_at(grid)
    plug_area = np.where(in_plug, 2.0 * np.pi * rs * rs, 0.0)
    kernel = plug_kernel(geometry)
    return CompiledGeometry(
        geometry=geometry, plug=kernel, screw=screw_kernel(geometry), x_m=grid,
        section=section, plug_points=in_plug, screw_points=in_screw,
        plug_index=np.flatnonzero(in_plug),
        screw_shape=np.where(in_screw, screw_pressure_shape(geometry, grid), 0.0),
        torque_factor_m2=np.where(in_screw, 2.0 * leading + shaft, plug_area),
        modified_factor_m2=np.where(in_screw, leading + shaft, plug_area),
        plug_grid=plug_grid(kernel, grid[in_plug]),
        warnings=_geometry_warnings(geometry),
    )


def _geometry_warnings(geometry: Geometry) -> tuple[ModelWarning, ...]:
    found: list[ModelWarning] = []
    if geometry.plug_length_m == 0.0:
        found.append(ModelWarning(WarningCode.NO_PLUG, "the flights end at the outlet: no plug "
                                  "seals the reactor, so the pressure peak is the backpressure"))
    narrow = [n for n in geometry.nodes
              if (n.case_radius_m - n.shaft_radius_m) < NARROW_ANNULUS_RATIO * n.case_radius_m]
    if narrow:
        found.append(ModelWarning(WarningCode.NARROW_ANNULUS, f"annulus gap below "
                                  f"{NARROW_ANNULUS_RATIO:.0%} of the case radius at x = "
                                  f"{narrow[0].x_m} m: growth scales as 1/gap, results are "
                                  "very sensitive to the radii"))
    steep = math.tan(math.radians(STEEP_TAPER_DEG))
    for s in geometry.sections:
        if max(abs(s.case_slope), abs(s.shaft_slope)) > steep:
            found.append(ModelWarning(WarningCode.STEEP_TAPER, f"taper steeper than "
                                      f"{STEEP_TAPER_DEG:.0f}° between x = {s.x0_m} and "
                                      f"{s.x1_m} m: the slice balance (Eq. 48) is rough there"))
            break
    if any(s.kind == "plug" and s.shaft_slope != 0.0 for s in geometry.sections):
        found.append(ModelWarning(WarningCode.SHAFT_TAPER_IN_PLUG, "the shaft radius changes "
                                  "in the plug: Eq. 59 was derived for a constant shaft, so the "
                                  "shaft's inclination is not in the force balance"))
    return tuple(found)


@dataclass(frozen=True)
class FeedstockTerms:
    """Feedstock-dependent coefficients for N scenes over one compiled geometry."""

    phi_w_rad: Array
    """Effective wall friction angle, shape (N, 1) [rad]"""
    mu_w: Array
    """tan φ_w,eff, shape (N, 1) [-]"""
    psi: Array
    """ψ_w, shape (N, 1) [-]"""
    a_c: Array
    """Eq. 59 case coefficient per piece, shape (N, S) [-]"""
    a_s: Array
    """Eq. 59 shaft coefficient, shape (N, 1) [-]"""


_RAD_PER_DEG = math.pi / 180.0


def feedstock_terms(kernel: PlugKernel, wall_deg: Array, internal_deg: Array,
                    walker_case: Array, walker_shaft: Array) -> FeedstockTerms:
    """Coefficients of Eqs. 33, 57-59 for arrays of feedstock properties (column vectors)."""
    phi_i = internal_deg * _RAD_PER_DEG
    phi_w = np.minimum(wall_deg * _RAD_PER_DEG, phi_i)
    sin_phi_i, omega_minus_phi_w = mohr_angles(phi_w, phi_i)
    psi = np.asarray(psi_from_mohr(sin_phi_i, omega_minus_phi_w, phi_w))
    script_a, script_b = taper_from_mohr(sin_phi_i, omega_minus_phi_w, kernel.alpha_rad[None, :])
    a_c, a_s = growth_coefficients(kernel, psi, np.asarray(script_a), np.asarray(script_b),
                                   walker_case, walker_shaft)
    return FeedstockTerms(phi_w, np.tan(phi_w), psi, a_c, a_s)


def evaluate(scene: Scene, method: str = "closed_form",
             ode: OdeOptions | None = None) -> ModelResult:
    """Evaluate the model for one scene.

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
    terms = feedstock_terms(compiled.plug, *(np.array([[v]]) for v in (
        fs.wall_friction_angle_deg, fs.internal_friction_angle_deg, fs.walker_case,
        fs.walker_shaft)))
    if method == "closed_form":
        solution = solve_plug_closed_form(compiled.plug, terms.a_c, terms.a_s)
        ln_plug = ln_pressure_at(compiled.plug_grid, solution, terms.a_c, terms.a_s)[0]
        return _assemble(scene, compiled, terms, solution, ln_plug, compiled.screw, method)
    options = ode or OdeOptions()
    exact = evaluate(scene)  # raises ModelRangeError before the solver can overflow
    solution, ln_plug = solve_plug_ode(compiled.plug, terms.a_c, terms.a_s, options,
                                       compiled.x_m[compiled.plug_points])
    result = _assemble(scene, compiled, terms, solution, ln_plug,
                       screw_kernel_ode(scene.geometry, options), method)
    return _with_tolerance_check(result, exact, options)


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
    return dataclasses.replace(result, warnings=(*result.warnings, warning))


def _assemble(scene: Scene, compiled: CompiledGeometry, terms: FeedstockTerms,
              solution: PlugSolution, ln_plug: Array, screw: ScrewKernel,
              method: str) -> ModelResult:
    geometry, sigma = scene.geometry, scene.backpressure_pa
    ln_peak = float(solution.ln_peak[0])
    _check_range(ln_peak, sigma)
    mu = float(terms.mu_w[0, 0])
    k_t = 1.0 if scene.trailing_flight else 0.0
    ratio_fe = math.exp(float(solution.ln_flight_end[0]))
    per_unit_torque = TorqueBreakdown(
        plug_shaft_nm=2.0 * math.pi * mu * float(solution.shaft_integral_m3[0]),
        screw_shaft_nm=mu * ratio_fe * screw.shaft_m3,
        screw_leading_flight_nm=mu * ratio_fe * screw.leading_m3,
        screw_trailing_flight_nm=k_t * mu * ratio_fe * screw.leading_m3,
    )
    torque = per_unit_torque.scaled(sigma)
    x_peak = float(solution.x_peak_m[0]) if compiled.plug.count else geometry.flight_end_m
    ratio_peak = math.exp(ln_peak)
    return ModelResult(
        method=method, backpressure_pa=sigma, peak_pressure_pa=sigma * ratio_peak,
        peak_x_m=x_peak, flight_end_pressure_pa=sigma * ratio_fe, torque=torque,
        power_w=None if scene.screw_speed_rad_s is None
        else torque.total_nm * scene.screw_speed_rad_s,
        per_unit=PerUnitBackpressure(ratio_peak, ratio_fe, per_unit_torque),
        effective_wall_friction_angle_deg=math.degrees(float(terms.phi_w_rad[0, 0])),
        psi_w=float(terms.psi[0, 0]),
        plug_pieces=_plug_pieces(compiled.plug, terms, solution),
        profile_builder=functools.partial(_profile, compiled, ln_plug, ratio_fe, mu, sigma,
                                          scene.trailing_flight),
        warnings=compiled.warnings + _scene_warnings(scene, compiled, solution),
    )


def _profile(compiled: CompiledGeometry, ln_plug: Array, ratio_fe: float, mu: float,
             sigma: float, trailing_flight: bool) -> Profile:
    pressure_ratio = ratio_fe * compiled.screw_shape
    pressure_ratio[compiled.plug_index] = np.exp(ln_plug)
    factor = compiled.torque_factor_m2 if trailing_flight else compiled.modified_factor_m2
    return Profile(compiled.x_m, sigma * pressure_ratio, sigma * mu * pressure_ratio * factor,
                   compiled.section)


def _check_range(ln_peak: float, sigma: float) -> None:
    ln_sigma = math.log(sigma) if sigma > 0.0 else -math.inf
    if ln_peak > LN_PRESSURE_LIMIT or ln_peak + ln_sigma > LN_PRESSURE_LIMIT:
        raise ModelRangeError("peak_pressure_pa", f"ln(peak/backpressure) = {ln_peak:.4g}: the "
                              "pressure overflows a float (a long plug at high friction is far "
                              "outside the model's range)")


def _plug_pieces(kernel: PlugKernel, terms: FeedstockTerms,
                 solution: PlugSolution) -> tuple[PlugPiece, ...]:
    a_c, a_s = terms.a_c[0].tolist(), float(terms.a_s[0, 0])
    ln = solution.ln_nodes[0].tolist()
    pieces = []
    for p, ((rc0, rc1), (rs0, rs1)) in enumerate(kernel.end_radii_m):
        pieces.append(PlugPiece(
            x_up_m=float(kernel.node_x_m[p + 1]), x_down_m=float(kernel.node_x_m[p]),
            taper_half_angle_deg=kernel.alpha_deg[p],
            growth_down_per_m=(a_c[p] * rc0 + a_s * rs0) / (rc0 * rc0 - rs0 * rs0),
            growth_up_per_m=(a_c[p] * rc1 + a_s * rs1) / (rc1 * rc1 - rs1 * rs1),
            pressure_ratio=math.exp(ln[p + 1] - ln[p])))
    return tuple(pieces)


def _scene_warnings(scene: Scene, compiled: CompiledGeometry,
                    solution: PlugSolution) -> tuple[ModelWarning, ...]:
    found: list[ModelWarning] = []
    fs = scene.feedstock
    if fs.wall_friction_capped:
        found.append(ModelWarning(WarningCode.WALL_FRICTION_CAPPED, f"wall friction angle "
                                  f"{fs.wall_friction_angle_deg}° exceeds the internal friction "
                                  f"angle {fs.internal_friction_angle_deg}° (Eq. 28 undefined): "
                                  "the material shears next to the wall, φ_w,eff = φ_i "
                                  "(Nedderman 1992)"))
    kernel = compiled.plug
    if solution.falls_upstream.any():
        falling = np.flatnonzero(solution.falls_upstream[0])
        spans = ", ".join(f"{kernel.x_down_m[p] - kernel.length_m[p]:.4g}-{kernel.x_down_m[p]:.4g}"
                          for p in falling)
        found.append(ModelWarning(WarningCode.PRESSURE_FALLS_UPSTREAM, f"on x = {spans} m the "
                                  "area term of Eq. 59 outweighs friction, so the predicted "
                                  "pressure falls upstream (the thesis' known failure, §7.1)"))
    ln_peak, ln_fe = float(solution.ln_peak[0]), float(solution.ln_flight_end[0])
    if kernel.count and ln_peak > ln_fe + 1e-12 * max(1.0, abs(ln_peak)):
        found.append(ModelWarning(WarningCode.PEAK_NOT_AT_FLIGHT_END, f"the pressure peaks at "
                                  f"x = {float(solution.x_peak_m[0]):.4g} m, not at the end of the "
                                  "flights as DEM shows; the screw section still starts from the "
                                  "flight-end pressure"))
    if ln_peak > math.log(EXTREME_GROWTH_RATIO):
        found.append(ModelWarning(WarningCode.EXTREME_GROWTH, f"peak pressure is "
                                  f"{math.exp(ln_peak):.3g} × the backpressure: beyond any real "
                                  "plug's strength, the prediction means 'seizure', not a number"))
    return tuple(found)
