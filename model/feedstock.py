"""Feedstock (bulk material) properties and the Mohr-circle stress ratios of the plug model.

Friction angles are given in degrees at the interface and used in radians inside. All functions
accept floats or numpy arrays (they broadcast), so batch evaluation uses the same code.

Reference: thesis §5.2.1 (Eqs. 24-38, 51-58) and §6.2 (Eqs. 77-81); Nedderman, *Statics and
Kinematics of Granular Materials* (1992) for the wall-rougher-than-material treatment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from model.errors import ModelInputError

FloatOrArray = float | npt.NDArray[np.float64]


class _FloatMath:
    """The numpy functions the formulas below use, for Python floats: one scene's Mohr circle
    costs a few math calls instead of a few numpy ufunc calls on scalars (~3× slower)."""

    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    tan = staticmethod(math.tan)
    arcsin = staticmethod(math.asin)
    log = staticmethod(math.log)
    minimum = staticmethod(min)
    maximum = staticmethod(max)


def math_for(value: object, other: object = 0.0) -> Any:
    """``math`` (as :class:`_FloatMath`) when both values are floats, else ``numpy``: the same
    formula then serves one scene and a batch.

    >>> math_for(0.5, 1.0) is np, math_for(np.array([0.5]), 1.0) is np
    (False, True)
    """
    return _FloatMath if isinstance(value, float) and isinstance(other, float) else np


def effective_wall_friction_rad(phi_w_rad: FloatOrArray, phi_i_rad: FloatOrArray) -> FloatOrArray:
    """Wall friction angle actually mobilised at the wall [rad].

    When the wall is rougher than the material (sin φ_w > sin φ_i, so Eq. 28 has no solution),
    the material shears inside itself next to the wall and the wall stress ratio is capped by the
    internal yield locus: φ_w,eff = φ_i (Nedderman 1992). The cap applies to pressure *and*
    torque, since both use the shear stress the wall can transmit.

    >>> float(effective_wall_friction_rad(0.9, 0.8))
    0.8
    """
    capped: FloatOrArray = math_for(phi_w_rad, phi_i_rad).minimum(phi_w_rad, phi_i_rad)
    return capped


def omega_rad(phi_w_rad: FloatOrArray, phi_i_rad: FloatOrArray) -> FloatOrArray:
    """Angle ω of the Mohr-circle construction, Eq. 28: ω = asin(sin φ_w / sin φ_i) [rad].

    Valid for 0 ≤ φ_w ≤ φ_i < 90°; callers pass the effective wall friction angle so the ratio
    never exceeds 1 (it is clipped against rounding).

    >>> round(float(omega_rad(0.291, 1.047)), 6)  # Table 7.1 inputs
    0.337716
    """
    xp = math_for(phi_w_rad, phi_i_rad)
    return _omega(xp, phi_w_rad, xp.sin(phi_i_rad))


def _omega(xp: Any, phi_w_rad: FloatOrArray, sin_phi_i: FloatOrArray) -> FloatOrArray:
    omega: FloatOrArray = xp.arcsin(xp.minimum(xp.sin(phi_w_rad) / sin_phi_i, 1.0))
    return omega


class MohrTerms(NamedTuple):
    """The Mohr-circle quantities Eqs. 33, 57 and 58 are built from (active failure at a wall).

    Each field is a float (one scene) or an array with the batch shape.
    """

    sin_phi_i: FloatOrArray
    """sin φ_i [-]"""
    omega_minus_phi_w: FloatOrArray
    """ω − φ_w, Eq. 28 [rad]"""
    radial: FloatOrArray
    """1 − sin φ_i cos(ω − φ_w): σ_rr/P at an axial wall (Eq. 29), σ_c/P on an inclined one
    (Eq. 51) [-]"""
    axial: FloatOrArray
    """1 + sin φ_i cos(ω − φ_w): σ_zz/P at an axial wall (Eq. 30) [-]"""
    shear: FloatOrArray
    """sin φ_i sin(ω − φ_w): τ/P on an inclined wall (Eq. 52) [-]"""
    tan_phi_w: FloatOrArray
    """μ_w = tan φ_w: shear over normal stress at a slipping wall (Eq. 31) [-]"""


def mohr_terms(phi_w_rad: FloatOrArray, phi_i_rad: FloatOrArray) -> MohrTerms:
    """:class:`MohrTerms` for effective wall friction angle φ_w and internal friction angle φ_i
    [rad] (Eqs. 28-30, 51, 52). Valid for 0 ≤ φ_w ≤ φ_i < 90° (φ_w capped by the caller, see
    :func:`effective_wall_friction_rad`); floats or arrays.

    >>> m = mohr_terms(0.291, 1.047)  # Table 7.1
    >>> round(m.radial + m.axial, 12), round(float(m.tan_phi_w), 6)  # σ_rr + σ_zz = 2P
    (2.0, 0.299502)
    """
    xp = math_for(phi_w_rad, phi_i_rad)
    sin_phi_i = xp.sin(phi_i_rad)
    omega_minus_phi_w = _omega(xp, phi_w_rad, sin_phi_i) - phi_w_rad
    sc = sin_phi_i * xp.cos(omega_minus_phi_w)
    return MohrTerms(sin_phi_i, omega_minus_phi_w, 1.0 - sc, 1.0 + sc,
                     sin_phi_i * xp.sin(omega_minus_phi_w), xp.tan(phi_w_rad))


def psi_from_mohr(terms: MohrTerms) -> FloatOrArray:
    """Eq. 33 from :func:`mohr_terms`' output: ψ_w = tan φ_w σ_rr/σ_zz [-]."""
    return terms.tan_phi_w * terms.radial / terms.axial


def taper_from_mohr(terms: MohrTerms,
                    alpha_rad: FloatOrArray) -> tuple[FloatOrArray, FloatOrArray]:
    """Eqs. 57 and 58 from :func:`mohr_terms`' output (broadcast against α) [-]."""
    denominator = 1.0 + terms.sin_phi_i * np.cos(terms.omega_minus_phi_w - 2.0 * alpha_rad)
    return terms.radial / denominator, terms.shear / denominator


def psi_w(phi_w_rad: FloatOrArray, phi_i_rad: FloatOrArray) -> FloatOrArray:
    """Wall shear-to-axial stress ratio ψ_w, Eq. 33 [-].

    ψ_w = tan φ_w (1 − sin φ_i cos(ω − φ_w)) / (1 + sin φ_i cos(ω − φ_w)).
    Inputs in [rad]; φ_w is the effective wall friction angle.

    >>> round(float(psi_w(0.291, 1.047)), 6)  # Table 7.1 inputs
    0.021683
    """
    return psi_from_mohr(mohr_terms(phi_w_rad, phi_i_rad))


def taper_coefficients(
    phi_w_rad: FloatOrArray, phi_i_rad: FloatOrArray, alpha_rad: FloatOrArray
) -> tuple[FloatOrArray, FloatOrArray]:
    """The inclined-wall stress ratios 𝒜 and ℬ of Eqs. 57 and 58 [-].

    𝒜 = (1 − sin φ_i cos(ω − φ_w)) / (1 + sin φ_i cos(ω − φ_w − 2α)),
    ℬ = sin φ_i sin(ω − φ_w) / (1 + sin φ_i cos(ω − φ_w − 2α)),
    with α the case half-angle [rad], positive when the case radius grows upstream. At α = 0,
    ℬ = ψ_w exactly (so Eq. 59 reduces to Eq. 42).

    >>> a, b = taper_coefficients(0.291, 1.047, 0.0)
    >>> bool(abs(b - psi_w(0.291, 1.047)) < 1e-15)
    True
    """
    return taper_from_mohr(mohr_terms(phi_w_rad, phi_i_rad), alpha_rad)


KETTERHAGEN_MU_PP = (0.25, 0.5, 0.7, 0.75)
"""DEM particle–particle friction coefficients μ_pp of the Ketterhagen table [-]"""
KETTERHAGEN_PHI_I_DEG = (37.5, 50.0, 60.0, 62.5)
"""Internal friction angle φ_i for each μ_pp [deg].

Ketterhagen et al. (2009), upper (non-rotating sphere) curve of thesis Fig. 6.5. The figure is
not in the text and the thesis never prints a μ_pp → φ_i pair, so **no point of this table is
stated by the thesis**; each rests on the text as follows.

* μ_pp 0.5 → 50°, *inferred*. Table 7.3 gives φ_i = 0.873 rad "(50 degrees)" for the screw
  simulation, and §7.1 says only that "the DEM simulations use a particle-particle coefficient
  of friction, which corresponds roughly to a 50° internal angle of friction", without naming
  the coefficient. 0.5 is read as that coefficient because it is the base value of the screw
  runs (Table 4.2 varies μ_pp over 0.25, 0.5, 0.75 around "the base value").
* μ_pp 0.7 → 60°, *inferred*. Table 7.1 gives φ_i = 1.047 rad (60°), "chosen using
  Figure 6.5", for the straight plug simulation, whose μ_pp is 0.7 (Table 4.3). The same
  μ_pp 0.7 of the converging plug simulation (Table 4.4) is given φ_i = 1.134 rad (65°) in
  Table 7.2, so the thesis reads its own figure two ways; the table keeps Table 7.1's 60°.
* μ_pp 0.25 → 37.5° and 0.75 → 62.5°, *extrapolated*: the straight line through the two
  inferred points (50° per unit μ_pp), carried to the ends of the DEM range of Table 4.2. The
  corners of the 27-case sweep (:mod:`model.sweep`) rest on them; with Table 7.2's 65° instead
  of 60° the same line would give 31.25° and 68.75°.

MODEL_NOTES.md reads the figure the same way (μ_pp 0.5 ≈ 50°, 0.7 ≈ 60–65°).
"""


def internal_friction_from_dem_deg(mu_pp: float) -> float:
    """Internal friction angle [deg] for a DEM particle-particle friction coefficient μ_pp [-].

    Linear interpolation in :data:`KETTERHAGEN_PHI_I_DEG` (thesis Fig. 6.5, whose curve is not
    in the text: the table's points are inferred from Tables 7.1 and 7.3 and extrapolated, see
    there), valid for 0.25 ≤ μ_pp ≤ 0.75.

    >>> internal_friction_from_dem_deg(0.5)
    50.0
    """
    low, high = KETTERHAGEN_MU_PP[0], KETTERHAGEN_MU_PP[-1]
    if not (math.isfinite(mu_pp) and low <= mu_pp <= high):
        raise ModelInputError("mu_pp", f"must be within {low}-{high} (table range), got {mu_pp}")
    return float(np.interp(mu_pp, KETTERHAGEN_MU_PP, KETTERHAGEN_PHI_I_DEG))


@dataclass(frozen=True, slots=True)
class Feedstock:
    """A bulk material as the plug model sees it.

    Validity: 0 ≤ φ_w < 90°, 0 < φ_i < 90°, Walker factors > 0. φ_w > φ_i is accepted and
    capped (see :func:`effective_wall_friction_rad`); the result then carries a
    ``WALL_FRICTION_CAPPED`` warning.

    >>> fs = Feedstock(wall_friction_angle_deg=21.8, internal_friction_angle_deg=50.0)
    >>> round(fs.wall_friction_coefficient, 3)
    0.4
    """

    wall_friction_angle_deg: float
    """Wall friction angle φ_w, material on steel [deg]"""
    internal_friction_angle_deg: float
    """Effective internal friction angle φ_i [deg]"""
    walker_case: float = 1.0
    """Walker distribution factor at the case, D_c = σ_zz(R_c)/σ̄_zz, Eq. 22 [-]"""
    walker_shaft: float = 1.0
    """Walker distribution factor at the shaft, D_s = σ_zz(R_s)/σ̄_zz, Eq. 23 [-]"""
    name: str = "feedstock"
    """Human-readable name"""

    def __post_init__(self) -> None:
        _check_range("feedstock.wall_friction_angle_deg", self.wall_friction_angle_deg, 0.0, 90.0,
                     low_inclusive=True)
        _check_range("feedstock.internal_friction_angle_deg", self.internal_friction_angle_deg,
                     0.0, 90.0, low_inclusive=False)
        for field in ("walker_case", "walker_shaft"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0.0):
                raise ModelInputError(f"feedstock.{field}", f"must be finite and > 0, got {value}")

    @classmethod
    def from_dem(cls, mu_pb: float, mu_pp: float, name: str = "DEM material") -> Feedstock:
        """Build a feedstock from DEM friction coefficients.

        φ_w = atan μ_pb (Eq. 81); φ_i from μ_pp by the Ketterhagen table (Fig. 6.5, read as
        :data:`KETTERHAGEN_PHI_I_DEG` explains: inferred, not stated by the thesis).

        >>> fs = Feedstock.from_dem(mu_pb=0.4, mu_pp=0.5)
        >>> round(fs.wall_friction_angle_deg, 2), fs.internal_friction_angle_deg
        (21.8, 50.0)
        """
        if not (math.isfinite(mu_pb) and mu_pb >= 0.0):
            raise ModelInputError("mu_pb", f"must be finite and >= 0, got {mu_pb}")
        return cls(math.degrees(math.atan(mu_pb)), internal_friction_from_dem_deg(mu_pp),
                   name=name)

    @property
    def wall_friction_capped(self) -> bool:
        """True when φ_w > φ_i and the wall friction is capped at φ_i."""
        return self.wall_friction_angle_deg > self.internal_friction_angle_deg

    @property
    def effective_wall_friction_angle_rad(self) -> float:
        """Mobilised wall friction angle min(φ_w, φ_i) [rad]"""
        return math.radians(min(self.wall_friction_angle_deg, self.internal_friction_angle_deg))

    @property
    def internal_friction_angle_rad(self) -> float:
        """Internal friction angle φ_i [rad]"""
        return math.radians(self.internal_friction_angle_deg)

    @property
    def wall_friction_coefficient(self) -> float:
        """Mobilised wall friction coefficient μ_w = tan φ_w,eff [-]"""
        return math.tan(self.effective_wall_friction_angle_rad)

    @property
    def psi_w(self) -> float:
        """Wall stress ratio ψ_w of Eq. 33 [-]"""
        return float(psi_w(self.effective_wall_friction_angle_rad,
                           self.internal_friction_angle_rad))


def _check_range(field: str, value: float, low: float, high: float, *, low_inclusive: bool) -> None:
    ok_low = value >= low if low_inclusive else value > low
    if not (math.isfinite(value) and ok_low and value < high):
        bracket = "[" if low_inclusive else "("
        raise ModelInputError(field, f"must be in {bracket}{low}, {high}), got {value}")
