"""Screw-section pressure (Eq. 63) and the torque per axial length of both sections (§5.3).

Screw-section pressure, as read in MODEL_NOTES.md (the flighted length L_f − L_h replaces the
printed L_f, since P = 0 through the hopper):

    P(x) = P_max ((x − L_h)/(L_f − L_h))²,   L_h < x ≤ L_f,   P_max = σ̄_zz at the plug inlet

Torque per axial length (Eq. 73, with w and k_t from the notes; R̄ = (R_c + R_s)/2,
h = R_c − R_s, φ̄_h from Eq. 76):

    dT/dx = P μ_w / sin φ̄_h · ( (1 + k_t) h cos φ̄_h R̄  +  w cos² φ̄_h R_s )
              leading (+ trailing) flights                  shaft

and in the plug (Eq. 66): dT/dx = 2π R_s² μ_w P. The geometric factors do not depend on the
feedstock, so their integrals against the ξ² pressure shape are computed once per geometry, by
Gauss–Legendre quadrature of order :data:`SCREW_GAUSS_ORDER` on each linear piece (the
integrand is analytic there, so the rule converges geometrically; see ``docs/model.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp

from model.errors import ModelIntegrationError
from model.geometry import Geometry, channel_width_m, helix_angle_rad
from model.plug import OdeOptions, gauss_legendre

Array = npt.NDArray[np.float64]

SCREW_GAUSS_ORDER = 16
"""Gauss–Legendre nodes per linear piece of the flighted section"""


def screw_pressure_shape(geometry: Geometry, x_m: npt.ArrayLike) -> Array:
    """P(x)/P_max of Eq. 63 (as read in the notes): 0 in the hopper, ξ² over the flights [-].

    >>> from model.demo import demo_geometry
    >>> g = demo_geometry()
    >>> float(screw_pressure_shape(g, g.flight_end_m))
    1.0
    """
    x = np.asarray(x_m, dtype=float)
    xi = (x - geometry.hopper_end_m) / (geometry.flight_end_m - geometry.hopper_end_m)
    return np.where(x <= geometry.hopper_end_m, 0.0, np.clip(xi, 0.0, 1.0) ** 2)


def flight_factors_m2(geometry: Geometry, x_m: Array) -> tuple[Array, Array]:
    """Geometric torque factors per unit pressure and unit μ_w at x [m²].

    Returns (leading-flight factor h cos φ̄_h R̄ / sin φ̄_h, shaft factor w cos² φ̄_h R_s /
    sin φ̄_h); multiply by μ_w·P to get N·m per m. The trailing flight is k_t × leading.
    """
    rc, rs, pitch = geometry.radii_at(x_m)
    mean = 0.5 * (rc + rs)
    phi = helix_angle_rad(pitch, mean)
    cot = 2.0 * np.pi * mean / pitch  # cos φ̄_h / sin φ̄_h, exact from Eq. 76
    width = channel_width_m(pitch, mean, geometry.flight_thickness_m)
    return (rc - rs) * mean * cot, width * np.cos(phi) * rs * cot


@dataclass(frozen=True)
class ScrewKernel:
    """Geometry-only integrals of the flighted section against the Eq. 63 pressure shape."""

    leading_m3: float
    """∫ ξ² h cos φ̄_h R̄ / sin φ̄_h dx over the flights [m³]"""
    shaft_m3: float
    """∫ ξ² w cos² φ̄_h R_s / sin φ̄_h dx over the flights [m³]"""


def screw_kernel(geometry: Geometry) -> ScrewKernel:
    """Integrate the screw-section factors by Gauss–Legendre on every flighted piece."""
    t, w = gauss_legendre(SCREW_GAUSS_ORDER)
    pieces = [s for s in geometry.sections if s.kind == "screw"]
    x0 = np.array([s.x0_m for s in pieces])
    width = np.array([s.length_m for s in pieces])
    x = (x0[:, None] + width[:, None] * t).ravel()
    weight = (width[:, None] * w).ravel()
    shape = screw_pressure_shape(geometry, x)
    leading, shaft = flight_factors_m2(geometry, x)
    return ScrewKernel(float(weight @ (shape * leading)), float(weight @ (shape * shaft)))


def screw_kernel_ode(geometry: Geometry, options: OdeOptions) -> ScrewKernel:
    """The same integrals as :func:`screw_kernel`, by scipy's ``solve_ivp`` (cross-check)."""

    def rhs(x: float, _y: Array) -> list[float]:
        leading, shaft = flight_factors_m2(geometry, np.array([x]))
        shape = float(screw_pressure_shape(geometry, x))
        return [shape * float(leading[0]), shape * float(shaft[0])]

    totals = np.zeros(2)
    for s in (s for s in geometry.sections if s.kind == "screw"):
        sol = solve_ivp(rhs, (s.x0_m, s.x1_m), totals, method=options.method, rtol=options.rtol,
                        atol=options.atol)
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            raise ModelIntegrationError(f"ODE integrator ({options.method}) failed on the flights "
                                        f"between x = {s.x0_m} and {s.x1_m} m: {sol.message}")
        totals = sol.y[:, -1]
    return ScrewKernel(float(totals[0]), float(totals[1]))
