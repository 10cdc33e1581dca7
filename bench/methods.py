"""Alternative numerical methods for the model result, for :mod:`bench.model_bench` only.

Every method computes the same two numbers as :func:`model.evaluate` — the peak pressure and the
total torque (plug + screw section) — from the same equations (MODEL_NOTES.md), and differs only
in how the integrals are done:

* ``ln σ̄`` over the plug, ∫ g dz with g from Eq. 42/59;
* the plug torque, Eq. 66: T_plug = 2π μ_w ∫ R_s² σ̄ dz;
* the screw-section torque, Eq. 73: T_screw = μ_w P_max ∫ ξ² f dx, with ξ² the Eq. 63 pressure
  shape and f = ((1 + k_t) h cos φ̄_h R̄ + w cos² φ̄_h R_s) / sin φ̄_h.

Grids are laid per linear piece of the profile (``Geometry.sections``), so every node is a grid
point and no rule straddles a kink of the profile. The integrands (g and f) are written here from
the equations, not taken from ``model``'s kernels; only the feedstock's stress ratios (Eqs. 28, 33,
57, 58) are taken from :mod:`model.feedstock`.

Methods:

* :func:`rectangle` — the thesis' own sums (Eqs. 67/68, 74/75) on a uniform grid of step Δz:
  ln σ̄ by the midpoint rule of g, torque as Σ ΔT with ΔT = dT/dx at the interval's averaged radii,
  pitch and pressure (the average of the interval ends) times Δz.
* :func:`trapezoid` — the trapezoid rule with ``steps`` intervals per piece, for ∫ g (cumulative)
  and both torque integrals.
* :func:`gauss_legendre` — one ``order``-point Gauss–Legendre rule per piece, no panelling; σ̄ at
  the plug torque's nodes comes from a nested rule of the same order on [0, z].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt

from model import OdeOptions, Scene, evaluate
from model.feedstock import effective_wall_friction_rad, psi_w, taper_coefficients
from model.geometry import Section

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Estimate:
    """What every method returns."""

    peak_pressure_pa: float
    """Largest solid pressure found [Pa]"""
    total_torque_nm: float
    """Plug + screw-section torque [N·m]"""


@dataclass(frozen=True)
class PlugPieceTerms:
    """One linear plug piece seen from its downstream end; z runs upstream from it [m]."""

    length_m: float
    """Axial length [m]"""
    case_down_m: float
    """Case radius at the downstream end [m]"""
    shaft_down_m: float
    """Shaft radius at the downstream end [m]"""
    case_slope: float
    """tan α = dR_c/dz, case growth per metre upstream [-]"""
    shaft_slope: float
    """dR_s/dz [-]"""
    coeff_case: float
    """2 (D_c 𝒜 tan α + D_c ℬ − tan α): the R_c coefficient of Eq. 59's numerator [-]"""
    coeff_shaft: float
    """2 D_s ψ_w: the R_s coefficient of Eq. 59's numerator [-]"""

    def radii_m(self, z_m: Array) -> tuple[Array, Array]:
        """Case and shaft radius at upstream distances z [m]."""
        return (self.case_down_m + self.case_slope * z_m,
                self.shaft_down_m + self.shaft_slope * z_m)

    def growth_per_m(self, z_m: Array) -> Array:
        """g = d ln σ̄ / dz of Eq. 59 (Eq. 42 when tan α = 0) [1/m]."""
        rc, rs = self.radii_m(z_m)
        return (self.coeff_case * rc + self.coeff_shaft * rs) / (rc * rc - rs * rs)


@dataclass(frozen=True)
class SceneTerms:
    """A scene reduced to what the integrals need (built per evaluation, and timed with it)."""

    backpressure_pa: float
    """σ_out [Pa]"""
    mu_w: float
    """tan φ_w,eff [-]"""
    flight_faces: float
    """1 + k_t: flight faces carrying shear (2 in the thesis model) [-]"""
    flight_thickness_m: float
    """e [m]"""
    hopper_end_m: float
    """L_h [m]"""
    flight_end_m: float
    """L_f [m]"""
    plug: tuple[PlugPieceTerms, ...]
    """Plug pieces, outlet first"""
    screw: tuple[Section, ...]
    """Flighted pieces, inlet first"""


def scene_terms(scene: Scene) -> SceneTerms:
    """Reduce a scene to :class:`SceneTerms` (Eqs. 28, 33, 57-59)."""
    fs, g = scene.feedstock, scene.geometry
    phi_i = math.radians(fs.internal_friction_angle_deg)
    phi_w = float(effective_wall_friction_rad(math.radians(fs.wall_friction_angle_deg), phi_i))
    psi = float(psi_w(phi_w, phi_i))
    plug = []
    for s in reversed(g.sections):
        if s.kind != "plug":
            continue
        tan_a = s.case_slope if s.case0_m != s.case1_m else 0.0
        script_a, script_b = taper_coefficients(phi_w, phi_i, math.atan(tan_a))
        coeff_case = 2.0 * fs.walker_case * (float(script_a) * tan_a + float(script_b)) - 2 * tan_a
        plug.append(PlugPieceTerms(
            length_m=s.length_m, case_down_m=s.case1_m, shaft_down_m=s.shaft1_m,
            case_slope=tan_a, shaft_slope=s.shaft_slope if s.shaft0_m != s.shaft1_m else 0.0,
            coeff_case=coeff_case, coeff_shaft=2.0 * fs.walker_shaft * psi))
    return SceneTerms(
        backpressure_pa=scene.backpressure_pa, mu_w=math.tan(phi_w),
        flight_faces=2.0 if scene.trailing_flight else 1.0, flight_thickness_m=g.flight_thickness_m,
        hopper_end_m=g.hopper_end_m, flight_end_m=g.flight_end_m, plug=tuple(plug),
        screw=tuple(s for s in g.sections if s.kind == "screw"))


# ------------------------------------------------------------------------------ shared pieces


def screw_geometry_at(piece: Section, x_m: Array) -> tuple[Array, Array, Array]:
    """Case radius, shaft radius and pitch at x on a flighted piece (linear) [m]."""
    frac = (x_m - piece.x0_m) / piece.length_m
    return (piece.case0_m + frac * (piece.case1_m - piece.case0_m),
            piece.shaft0_m + frac * (piece.shaft1_m - piece.shaft0_m),
            piece.pitch0_m + frac * (piece.pitch1_m - piece.pitch0_m))


def screw_factor_m2(terms: SceneTerms, case_m: Array, shaft_m: Array, pitch_m: Array) -> Array:
    """f of Eq. 73 per unit pressure and unit μ_w [m²]: dT/dx = μ_w P f."""
    mean = 0.5 * (case_m + shaft_m)
    phi = np.arctan(pitch_m / (2.0 * np.pi * mean))  # Eq. 76
    cos_phi = np.cos(phi)
    width = pitch_m * cos_phi - terms.flight_thickness_m
    factor: Array = (terms.flight_faces * (case_m - shaft_m) * cos_phi * mean
                     + width * cos_phi**2 * shaft_m) / np.sin(phi)
    return factor


def pressure_shape(terms: SceneTerms, x_m: Array) -> Array:
    """ξ² of Eq. 63 (as read in MODEL_NOTES.md) over the flights [-]."""
    return ((x_m - terms.hopper_end_m) / (terms.flight_end_m - terms.hopper_end_m)) ** 2


@dataclass(frozen=True)
class PlugEstimate:
    """Plug results per unit backpressure."""

    ln_inlet: float
    """ln(σ̄/σ_out) at the end of the flights [-]"""
    ln_peak: float
    """Largest ln(σ̄/σ_out) found [-]"""
    torque_m3: float
    """Plug torque per unit backpressure, 2π μ_w ∫ R_s² σ̄/σ_out dz [N·m/Pa = m³]"""


def _finish(terms: SceneTerms, plug: PlugEstimate, screw_m3: float) -> Estimate:
    """Combine plug and screw integrals; ``screw_m3`` is μ_w ∫ ξ² f dx [m³]."""
    sigma = terms.backpressure_pa
    flight_end_pa = sigma * math.exp(plug.ln_inlet)
    torque_nm = sigma * plug.torque_m3 + flight_end_pa * screw_m3
    return Estimate(sigma * math.exp(plug.ln_peak), torque_nm)


def _steps(length_m: float, step_m: float) -> int:
    return max(1, round(length_m / step_m))


def _mean_ends(values: Array) -> Array:
    return 0.5 * (values[:-1] + values[1:])


def _trapezoid(values: Array, width_m: float) -> float:
    return float(width_m * (values.sum() - 0.5 * (values[0] + values[-1])))


# ------------------------------------------------------------------------------- rectangle


def rectangle(scene: Scene, step_m: float) -> Estimate:
    """The thesis' rectangle sums (Eqs. 67/68 and 74/75) with step Δz = ``step_m``."""
    terms = scene_terms(scene)
    return _finish(terms, _plug_rectangle(terms, step_m), _screw_rectangle(terms, step_m))


def _plug_rectangle(terms: SceneTerms, step_m: float) -> PlugEstimate:
    ln_start, ln_peak, integral = 0.0, 0.0, 0.0
    for piece in terms.plug:
        n = _steps(piece.length_m, step_m)
        width = piece.length_m / n
        z = np.linspace(0.0, piece.length_m, n + 1)
        growth = piece.growth_per_m(_mean_ends(z))
        ln = ln_start + np.concatenate(([0.0], np.cumsum(growth * width)))
        _, rs = piece.radii_m(z)
        integral += float(width * np.sum(_mean_ends(rs) ** 2 * _mean_ends(np.exp(ln))))
        ln_peak, ln_start = max(ln_peak, float(ln.max())), float(ln[-1])
    return PlugEstimate(ln_start, ln_peak, 2.0 * math.pi * terms.mu_w * integral)


def _screw_rectangle(terms: SceneTerms, step_m: float) -> float:
    total = 0.0
    for piece in terms.screw:
        n = _steps(piece.length_m, step_m)
        x = np.linspace(piece.x0_m, piece.x1_m, n + 1)
        rc, rs, pitch = screw_geometry_at(piece, x)
        factor = screw_factor_m2(terms, _mean_ends(rc), _mean_ends(rs), _mean_ends(pitch))
        total += float(piece.length_m / n * np.sum(_mean_ends(pressure_shape(terms, x)) * factor))
    return terms.mu_w * total


# ------------------------------------------------------------------------------- trapezoid


def trapezoid(scene: Scene, steps: int) -> Estimate:
    """Trapezoid rule with ``steps`` intervals on every linear piece."""
    terms = scene_terms(scene)
    return _finish(terms, _plug_trapezoid(terms, steps), _screw_trapezoid(terms, steps))


def _plug_trapezoid(terms: SceneTerms, steps: int) -> PlugEstimate:
    ln_start, ln_peak, integral = 0.0, 0.0, 0.0
    for piece in terms.plug:
        width = piece.length_m / steps
        z = np.linspace(0.0, piece.length_m, steps + 1)
        growth = piece.growth_per_m(z)
        ln = ln_start + np.concatenate(([0.0], np.cumsum(_mean_ends(growth) * width)))
        _, rs = piece.radii_m(z)
        integral += _trapezoid(rs * rs * np.exp(ln), width)
        ln_peak, ln_start = max(ln_peak, float(ln.max())), float(ln[-1])
    return PlugEstimate(ln_start, ln_peak, 2.0 * math.pi * terms.mu_w * integral)


def _screw_trapezoid(terms: SceneTerms, steps: int) -> float:
    total = 0.0
    for piece in terms.screw:
        x = np.linspace(piece.x0_m, piece.x1_m, steps + 1)
        factor = screw_factor_m2(terms, *screw_geometry_at(piece, x))
        total += _trapezoid(pressure_shape(terms, x) * factor, piece.length_m / steps)
    return terms.mu_w * total


# -------------------------------------------------------------------------- Gauss–Legendre


@cache
def _gauss_legendre(order: int) -> tuple[Array, Array]:
    """Nodes and weights on [0, 1]."""
    t, w = np.polynomial.legendre.leggauss(order)
    return 0.5 * (t + 1.0), 0.5 * w


def gauss_legendre(scene: Scene, order: int) -> Estimate:
    """One ``order``-point Gauss–Legendre rule per linear piece (no panelling)."""
    terms = scene_terms(scene)
    return _finish(terms, _plug_gauss(terms, order), _screw_gauss(terms, order))


def _plug_gauss(terms: SceneTerms, order: int) -> PlugEstimate:
    t, w = _gauss_legendre(order)
    ln_start, ln_peak, integral = 0.0, 0.0, 0.0
    for piece in terms.plug:
        z = piece.length_m * t
        inner = z * (piece.growth_per_m(z[:, None] * t[None, :]) @ w)  # ∫₀ᶻ g at each node
        _, rs = piece.radii_m(z)
        integral += float(piece.length_m * (w @ (rs * rs * np.exp(ln_start + inner))))
        ln_start += float(piece.length_m * (w @ piece.growth_per_m(z)))
        ln_peak = max(ln_peak, ln_start)
    return PlugEstimate(ln_start, ln_peak, 2.0 * math.pi * terms.mu_w * integral)


def _screw_gauss(terms: SceneTerms, order: int) -> float:
    t, w = _gauss_legendre(order)
    total = 0.0
    for piece in terms.screw:
        x = piece.x0_m + piece.length_m * t
        factor = screw_factor_m2(terms, *screw_geometry_at(piece, x))
        total += float(piece.length_m * (w @ (pressure_shape(terms, x) * factor)))
    return terms.mu_w * total


# ------------------------------------------------------------------------- the model itself


def closed_form(scene: Scene) -> Estimate:
    """The model's default: :func:`model.evaluate` (closed form, full result with profile)."""
    result = evaluate(scene)
    return Estimate(result.peak_pressure_pa, result.torque.total_nm)


def ode(scene: Scene, solver: str, rtol: float) -> Estimate:
    """The model's scipy cross-check, ``solve_ivp(method=solver)`` at rtol, atol = rtol·1e-4."""
    result = evaluate(scene, method="ode", ode=OdeOptions(method=solver, rtol=rtol,
                                                          atol=rtol * 1e-4))
    return Estimate(result.peak_pressure_pa, result.torque.total_nm)
