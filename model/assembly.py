"""The one assembly of the model chain (thesis Fig. 5.4), for one scene or a batch.

backpressure → plug pressure (§5.2.1) → screw-section pressure (Eq. 63) → torque (§5.3), all per
unit backpressure (the model is linear in it). Per-scene inputs have a batch shape B: ``()``
(floats) for one scene (:func:`model.chain.evaluate`), ``(N,)`` for a batch
(:func:`model.batch.evaluate_batch`); per-piece quantities have shape B + (S,). Both callers
run exactly the functions here; they differ only in how they package the numbers.

Geometry-only work is compiled once per geometry (:func:`compile_geometry`, LRU-cached).

>>> from model.demo import demo_geometry
>>> compiled = compile_geometry(demo_geometry())
>>> one = solve(compiled, 21.8, 50.0, 1.0, 1.0, 1e5)
>>> two = solve(compiled, np.array([21.8, 21.8]), np.array([50.0, 50.0]), 1.0, 1.0, 1e5)
>>> bool(one.torque_total_nm_per_pa == two.torque_total_nm_per_pa[1])
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Literal, NamedTuple, get_args

import numpy as np
import numpy.typing as npt

from model.diagnostics import WarningFacts, describe, geometry_flags, scene_flags
from model.errors import ModelInputError, ModelWarning
from model.feedstock import effective_wall_friction_rad, math_for, mohr_terms, psi_from_mohr
from model.geometry import Geometry
from model.plug import (
    BoolArray,
    FloatArray,
    PlugKernel,
    PlugSolution,
    growth_coefficients,
    plug_grid,
    plug_kernel,
    solve_plug_closed_form,
)
from model.screw import ScrewKernel, flight_factors_m2, screw_kernel, screw_pressure_shape

Array = npt.NDArray[np.float64]

PROFILE_POINTS = 121
"""Evenly spaced profile points added to the nodes and section ends"""

ScrewStart = Literal["flight_end", "peak"]
"""Which plug pressure is the screw section's P_max (Eq. 63), see :data:`SCREW_STARTS`"""
SCREW_STARTS: tuple[str, ...] = get_args(ScrewStart)
"""``flight_end`` (default): P_max = σ̄ at the plug inlet, the end of the flights, as
MODEL_NOTES.md fixes the reading. ``peak``: P_max = the largest plug pressure, as the thesis'
§5.1 says ("a screw section model ... that uses the peak pressure of the system"). They differ
only where the plug pressure peaks away from the flight end (a converging plug whose area term
wins, §7.1); Eq. 63 is linear in P_max, so the screw torque then scales by their ratio."""

_RAD_PER_DEG = math.pi / 180.0


def check_screw_start(value: object, field: str = "screw_start") -> ScrewStart:
    """``value`` if it is one of :data:`SCREW_STARTS`, else a :class:`ModelInputError`.

    >>> check_screw_start("peak")
    'peak'
    """
    if value == "flight_end":
        return "flight_end"
    if value == "peak":
        return "peak"
    raise ModelInputError(field, f"must be one of {', '.join(SCREW_STARTS)}, got {value!r}")


# ------------------------------------------------------------------------ compiled geometry


@dataclass(frozen=True)
class ProfileGrid:
    """Geometry-only data of the profile: a grid holding every node and both section ends."""

    x_m: Array
    """Profile grid [m]"""
    section: tuple[str, ...]
    """Section at each grid point"""
    plug_index: npt.NDArray[np.intp]
    """Indices of the grid points in the plug"""
    screw_shape: Array
    """Eq. 63 pressure shape ξ² on the grid, 0 outside the flights [-]"""
    torque_factor_m2: Array
    """dT/dx per unit μ_w·P on the grid, thesis model (Eqs. 66 and 73) [m²]"""
    modified_factor_m2: Array
    """The same without the trailing flight (Fig. 7.12) [m²]"""
    plug_ln_matrix: Array
    """ln σ̄/σ_out at the grid's plug points = this @ c (see :func:`~model.plug.plug_grid`)"""


def profile_grid(geometry: Geometry, kernel: PlugKernel) -> ProfileGrid:
    """The profile grid of a geometry: :data:`PROFILE_POINTS` even points plus every
    breakpoint."""
    x0, x_end = geometry.nodes[0].x_m, geometry.outlet_m
    grid = np.union1d(np.linspace(x0, x_end, PROFILE_POINTS), geometry.breakpoints_m)
    in_plug = grid > geometry.flight_end_m
    in_screw = (grid > geometry.hopper_end_m) & ~in_plug
    section = tuple("plug" if p else "screw" if s else "hopper"
                    for p, s in zip(in_plug.tolist(), in_screw.tolist(), strict=True))
    leading, shaft = flight_factors_m2(geometry, grid)
    _, rs, _ = geometry.radii_at(grid)
    plug_area = np.where(in_plug, 2.0 * np.pi * rs * rs, 0.0)
    return ProfileGrid(
        x_m=grid, section=section, plug_index=np.flatnonzero(in_plug),
        screw_shape=np.where(in_screw, screw_pressure_shape(geometry, grid), 0.0),
        torque_factor_m2=np.where(in_screw, 2.0 * leading + shaft, plug_area),
        modified_factor_m2=np.where(in_screw, leading + shaft, plug_area),
        plug_ln_matrix=plug_grid(kernel, grid[in_plug]))


@dataclass(frozen=True)
class CompiledGeometry:
    """Geometry-only quantities, computed once per geometry (see :func:`compile_geometry`)."""

    geometry: Geometry
    plug: PlugKernel
    screw: ScrewKernel
    warning_bits: int
    """Bits of the warnings that follow from the geometry alone"""
    warnings: tuple[ModelWarning, ...]
    """Those warnings"""

    @cached_property
    def profile(self) -> ProfileGrid:
        """The profile grid, built on first use (most evaluations need no profile)"""
        return profile_grid(self.geometry, self.plug)


@lru_cache(maxsize=256)
def compile_geometry(geometry: Geometry) -> CompiledGeometry:
    """Compile (and cache) the geometry-only parts of the model."""
    bits = geometry_flags(geometry)
    return CompiledGeometry(geometry, plug_kernel(geometry), screw_kernel(geometry), bits,
                            describe(bits, WarningFacts(geometry)))


# ------------------------------------------------------------------------------ feedstock


class FeedstockTerms(NamedTuple):
    """Feedstock-dependent coefficients for scenes of batch shape B over one compiled geometry."""

    phi_w_rad: FloatArray
    """Effective wall friction angle min(φ_w, φ_i), shape B [rad]"""
    mu_w: FloatArray
    """tan φ_w,eff, shape B [-]"""
    psi: FloatArray
    """ψ_w (Eq. 33), shape B [-]"""
    coefficients: Array
    """c = (a_c of every piece, a_s): Eq. 59's numerator coefficients, shape (S+1,) + B [-]"""
    capped: BoolArray
    """Whether φ_w > φ_i (Eq. 28 undefined, φ_w capped at φ_i), shape B"""

    @property
    def a_c(self) -> Array:
        """Eq. 59 case coefficient per piece, shape (S,) + B [-]"""
        return self.coefficients[:-1]

    @property
    def a_s(self) -> FloatArray:
        """Eq. 59 shaft coefficient, shape B [-]"""
        shaft: FloatArray = self.coefficients[-1]
        return shaft


def feedstock_terms(kernel: PlugKernel, wall_deg: FloatArray, internal_deg: FloatArray,
                    walker_case: FloatArray, walker_shaft: FloatArray) -> FeedstockTerms:
    """Coefficients of Eqs. 33, 57-59 for feedstock properties of batch shape B (friction
    angles [deg], Walker factors [-]); the wall friction is capped at φ_i (Nedderman 1992).
    Valid for 0 ≤ φ_w < 90°, 0 < φ_i < 90°, Walker factors > 0 (checked by the callers).

    >>> from model.demo import demo_geometry
    >>> terms = feedstock_terms(compile_geometry(demo_geometry()).plug, 60.0, 45.0, 1.0, 1.0)
    >>> bool(terms.capped), round(math.degrees(terms.phi_w_rad), 9)  # φ_w > φ_i: capped
    (True, 45.0)
    """
    phi_i = internal_deg * _RAD_PER_DEG
    phi_w = effective_wall_friction_rad(wall_deg * _RAD_PER_DEG, phi_i)
    mohr = mohr_terms(phi_w, phi_i)
    psi = psi_from_mohr(mohr)
    coefficients = growth_coefficients(kernel, mohr, psi, walker_case, walker_shaft)
    return FeedstockTerms(phi_w, mohr.tan_phi_w, psi, coefficients, wall_deg > internal_deg)


# ------------------------------------------------------------------------------- assembly


class Assembly(NamedTuple):
    """The model per unit backpressure for scenes of batch shape B."""

    terms: FeedstockTerms
    plug: PlugSolution
    screw_start: ScrewStart
    """Which pressure the screw section starts from"""
    screw_start_ratio: FloatArray
    """P_max/σ_out, P_max of Eq. 63, shape B [-]"""
    plug_shaft_nm_per_pa: FloatArray
    """Plug-section (shaft) torque, Eqs. 66-68, shape B [N·m/Pa]"""
    screw_shaft_nm_per_pa: FloatArray
    """Screw-section shaft torque, Eq. 73, shape B [N·m/Pa]"""
    screw_leading_nm_per_pa: FloatArray
    """Leading-flight torque, Eq. 73, shape B [N·m/Pa]"""
    screw_trailing_nm_per_pa: FloatArray
    """Trailing-flight torque, Eq. 73 (0 in the modified model of Fig. 7.12), shape B [N·m/Pa]"""

    @property
    def scene_flags(self) -> npt.NDArray[np.int64]:
        """Warning bits that depend on the scene, shape B (the geometry's are in
        ``CompiledGeometry.warning_bits``); computed on access"""
        return scene_flags(self.terms.capped, self.plug)

    @property
    def screw_nm_per_pa(self) -> FloatArray:
        """Screw-section torque, all faces, shape B [N·m/Pa]"""
        return self.screw_shaft_nm_per_pa + self.screw_leading_nm_per_pa \
            + self.screw_trailing_nm_per_pa

    @property
    def torque_total_nm_per_pa(self) -> FloatArray:
        """Total torque, shape B [N·m/Pa]"""
        return self.plug_shaft_nm_per_pa + self.screw_nm_per_pa


def assemble(terms: FeedstockTerms, solution: PlugSolution, screw: ScrewKernel,
             trailing_flight: bool, screw_start: ScrewStart) -> Assembly:
    """Torque per unit backpressure from the plug solution (one function for every caller).

    Plug shaft (Eq. 66): 2π μ_w ∫ R_s² σ̄/σ_out dx. Screw section (Eqs. 63, 73): μ_w P_max/σ_out
    times the flight integrals of ``screw``, the trailing flight counted with k_t = 1 (thesis)
    or 0 (``trailing_flight=False``, Fig. 7.12). P_max is the flight-end or the peak pressure
    (``screw_start``, see :data:`SCREW_STARTS`). Valid wherever ``solution`` is (its overflow
    check has run).

    >>> from model.demo import demo_geometry
    >>> c = compile_geometry(demo_geometry())
    >>> one = solve(c, 21.8, 50.0, 1.0, 1.0, 1e5)
    >>> modified = assemble(one.terms, one.plug, c.screw, False, "flight_end")
    >>> float(modified.screw_trailing_nm_per_pa), bool(modified.screw_leading_nm_per_pa > 0)
    (0.0, True)
    """
    ratio = (solution.flight_end_ratio if screw_start == "flight_end"
             else np.exp(solution.ln_peak))
    mu = terms.mu_w
    screw_scale = mu * ratio
    leading = screw_scale * screw.leading_m3
    return Assembly(
        terms=terms, plug=solution, screw_start=screw_start, screw_start_ratio=ratio,
        plug_shaft_nm_per_pa=2.0 * math.pi * mu * solution.shaft_integral_m3,
        screw_shaft_nm_per_pa=screw_scale * screw.shaft_m3,
        screw_leading_nm_per_pa=leading,
        screw_trailing_nm_per_pa=leading if trailing_flight else 0.0 * leading,
    )


def solve(compiled: CompiledGeometry, wall_deg: FloatArray, internal_deg: FloatArray,
          walker_case: FloatArray, walker_shaft: FloatArray, backpressure_pa: FloatArray,
          trailing_flight: bool = True, screw_start: ScrewStart = "flight_end",
          first_index: int = 0) -> Assembly:
    """The closed-form model for scenes of batch shape B over one compiled geometry.

    Inputs are assumed valid (the callers check them). The backpressure [Pa] only serves the
    overflow check (:func:`~model.plug.check_overflow`, whose error names scene
    ``first_index + i`` of a batch): everything returned is per pascal.
    """
    terms = feedstock_terms(compiled.plug, wall_deg, internal_deg, walker_case, walker_shaft)
    xp = math_for(backpressure_pa)
    floor = xp.log(xp.maximum(backpressure_pa, 1.0))
    solution = solve_plug_closed_form(compiled.plug, terms.coefficients, floor, first_index)
    return assemble(terms, solution, compiled.screw, trailing_flight, screw_start)


def scene_warnings(compiled: CompiledGeometry, assembly: Assembly, wall_deg: float,
                   internal_deg: float) -> tuple[ModelWarning, ...]:
    """The warnings of one scene (batch shape ``()``): the geometry's, then the scene's."""
    bits = int(assembly.scene_flags)
    if not bits:
        return compiled.warnings
    plug = assembly.plug
    facts = WarningFacts(
        compiled.geometry, compiled.plug, wall_deg, internal_deg,
        tuple(plug.falls_upstream.tolist()), float(plug.x_peak_m), float(plug.ln_peak),
        float(plug.ln_flight_end), assembly.screw_start)
    return compiled.warnings + describe(bits, facts)
