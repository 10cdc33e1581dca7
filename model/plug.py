"""Plug-section pressure, integrated from the outlet upstream (thesis §5.2.1).

Let z be the distance upstream from the downstream end of a linear plug piece. In every piece

    d ln σ̄_zz / dz = g(z),      σ̄_zz(z) = σ̄_zz(0) · exp(∫₀ᶻ g dz')      (Eq. 40/59; Eq. 41's
                                                                           missing exp restored)

    g = 2 (D_c 𝒜 R_c tan α + D_c ℬ R_c + D_s ψ_s R_s − R_c tan α) / (R_c² − R_s²)   (Eq. 59)

which is Eq. 42, g = 2 ψ_w (D_c R_c + D_s R_s)/(R_c² − R_s²), at α = 0 (ℬ = ψ_w). The
numerator is ``a_c R_c + a_s R_s`` with a_c = 2 D_c (𝒜 tan α + ℬ) − 2 tan α and a_s = 2 D_s ψ_w,
constant on a piece; with u = R_c − R_s and v = R_c + R_s, both linear in z,

    g = ½ [(a_c + a_s)/u + (a_c − a_s)/v]   ⇒   ∫₀ᶻ g = ½ [(a_c + a_s) Λ_u(z) + (a_c − a_s) Λ_v(z)]

with Λ_d(z) = ∫₀ᶻ dz'/d = (z/d₀) · log1p(y)/y, y = d' z / d₀ — the closed form (partial
fractions in R_c) that makes a piecewise-linear plug need no ODE solver. Λ depends on geometry
only, so a batch of feedstocks over one geometry costs a few array products.

Plug torque (Eq. 66) needs ∫ R_s² σ̄ dz: exact for a straight piece (an exponential), and by
Gauss–Legendre panels on a taper, each panel spanning at most :data:`PANEL_GROWTH` of ln σ̄ so
16 nodes reach machine precision. :func:`solve_plug_ode` integrates the same ODE with scipy as an
independent cross-check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache, cached_property
from typing import NamedTuple, TypeVar

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp
from scipy.special import exprel

from model.errors import ModelIntegrationError, ModelRangeError
from model.feedstock import MohrTerms
from model.geometry import Geometry, Section

Array = npt.NDArray[np.float64]
FloatArray = float | Array
"""A per-scene quantity: a float for one scene, an array of shape (N,) for a batch"""
BoolArray = bool | np.bool_ | npt.NDArray[np.bool_]
"""A per-scene (or per-piece) truth value: a bool for one scene, an array for a batch"""
_Item = TypeVar("_Item", bound=np.generic)

GAUSS_ORDER = 16
"""Gauss–Legendre nodes per panel"""
LN_PRESSURE_LIMIT = 700.0
"""Largest ln(peak/backpressure) accepted: e^700 ≈ 1e304, the edge of float range [-]"""
PANEL_GROWTH = 4.0
"""Largest bound on the change of ln σ̄ across one quadrature panel [-]"""


@cache
def gauss_legendre(n: int) -> tuple[Array, Array]:
    """Gauss–Legendre nodes and weights on [0, 1] (cached)."""
    t, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (t + 1.0), 0.5 * w


def log_integral(d0: Array, slope: Array, z: Array) -> Array:
    """Λ(z) = ∫₀ᶻ dz' / (d₀ + slope·z') for d₀ > 0 and d₀ + slope·z > 0 [1/m · m = -].

    Written as (z/d₀)·log1p(y)/y so it is exact and smooth through slope → 0 (Eq. 42 limit).

    >>> float(log_integral(np.array(2.0), np.array(0.0), np.array(3.0)))
    1.5
    >>> round(float(log_integral(np.array(1.0), np.array(1.0), np.array(1.0))), 12)
    0.693147180560
    """
    y = slope * z / d0
    small = np.abs(y) < 1e-8
    safe = np.where(small, 1.0, y)
    ratio = np.where(small, 1.0 - 0.5 * y + y * y / 3.0, np.log1p(safe) / safe)
    return z / d0 * ratio


@dataclass(frozen=True)
class PlugKernel:
    """Geometry-only data of the plug, pieces ordered from the outlet upstream.

    Arrays have one entry per plug piece (S of them). Slopes are per metre upstream.
    """

    x_down_m: Array
    """Downstream end of each piece [m]"""
    length_m: Array
    """Axial length [m]"""
    case0_m: Array
    """Case radius at the downstream end [m]"""
    shaft0_m: Array
    """Shaft radius at the downstream end [m]"""
    case_up_m: Array
    """Case radius at the upstream end [m]"""
    shaft_up_m: Array
    """Shaft radius at the upstream end [m]"""
    case_slope: Array
    """tan α: case-radius growth upstream [-]"""
    shaft_slope: Array
    """Shaft-radius growth upstream [-]"""
    lambda_c: Array
    """½(Λ_u + Λ_v) = ∫ R_c/(R_c² − R_s²) dz over the whole piece: ∫g = a_c λ_c + a_s λ_s [-]"""
    lambda_s: Array
    """½(Λ_u − Λ_v) = ∫ R_s/(R_c² − R_s²) dz over the whole piece [-]"""
    straight_pieces: npt.NDArray[np.intp]
    """Indices of pieces with constant radii (Eq. 42; exact torque integral)"""
    taper_pieces: npt.NDArray[np.intp]
    """Indices of the other pieces"""
    node_x_m: Array
    """x of the outlet and of each piece's upstream end, shape (S+1,) [m]"""

    @property
    def count(self) -> int:
        """Number of plug pieces S"""
        return int(self.length_m.size)

    @cached_property
    def alpha_rad(self) -> Array:
        """Case half-angle α of each piece [rad]"""
        return np.arctan(self.case_slope)

    @cached_property
    def alpha_deg(self) -> list[float]:
        """Case half-angle of each piece, as floats [deg]"""
        return list(np.degrees(self.alpha_rad).tolist())

    @cached_property
    def growth_matrix(self) -> Array:
        """This @ (2 D_c σ_c/P, 2 D_c τ/P, sin φ_i cos(ω − φ_w), sin φ_i sin(ω − φ_w), a_s, 1)
        gives the numerators (S+1) and denominators (S+1) of c = (a_c, a_s), see
        :func:`growth_coefficients`; shape (2S+2, 6) [-]"""
        count, t = self.count, self.case_slope
        cos2, sin2 = np.cos(2.0 * self.alpha_rad), np.sin(2.0 * self.alpha_rad)
        numerator = np.zeros((6, count + 1))
        numerator[0, :count] = t
        numerator[1, :count] = 1.0
        numerator[2, :count] = -2.0 * t * cos2
        numerator[3, :count] = -2.0 * t * sin2
        numerator[5, :count] = -2.0 * t
        numerator[4, count] = 1.0
        denominator = np.zeros((6, count + 1))
        denominator[2, :count] = cos2
        denominator[3, :count] = sin2
        denominator[5, :] = 1.0
        return np.concatenate([numerator, denominator], axis=1).T.copy()

    @cached_property
    def piece_index(self) -> npt.NDArray[np.intp]:
        """0 … S−1"""
        return np.arange(self.count)

    def ln_matrix(self, piece: npt.NDArray[np.intp], lambda_c: Array,
                  lambda_s: Array) -> Array:
        """ln(σ̄/σ_out) at fixed plug positions is linear in the coefficients c = (a_c of every
        piece, a_s): ln = this matrix @ c, shape (n, S+1) [-].

        A position on piece p with λ_c, λ_s from that piece's downstream end (see
        :meth:`local_lambdas`) has ln = Σ_{q<p} (a_c,q λ_c,q + a_s λ_s,q) + a_c,p λ_c + a_s λ_s.
        """
        matrix = np.zeros((piece.size, self.count + 1))
        below = self.piece_index[None, :] < piece[:, None]
        matrix[:, :-1] = np.where(below, self.lambda_c[None, :], 0.0)
        matrix[np.arange(piece.size), piece] = lambda_c
        matrix[:, -1] = np.concatenate([[0.0], np.cumsum(self.lambda_s)])[piece] + lambda_s
        return matrix

    @cached_property
    def linear(self) -> Array:
        """Everything of the closed form that is linear in c = (a_c, a_s), stacked (this @ c):
        minus the ln change over each straight piece (0 on tapers) (S rows), ln σ̄ at the nodes
        (S+1), g's numerator a_c R_c + a_s R_s at each piece's (downstream, upstream) ends (2S);
        shape (4S+1, S+1)."""
        count, pieces = self.count, self.piece_index
        drop = np.zeros((count, count + 1))
        drop[pieces, pieces] = -self.lambda_c
        drop[:, -1] = -self.lambda_s
        drop[self.taper_pieces] = 0.0
        nodes = self.ln_matrix(np.concatenate([[0], pieces]), np.concatenate(
            [[0.0], self.lambda_c]), np.concatenate([[0.0], self.lambda_s]))
        numerator = np.zeros((count, 2, count + 1))
        numerator[pieces, :, pieces] = np.stack([self.case0_m, self.case_up_m], axis=-1)
        numerator[:, :, -1] = np.stack([self.shaft0_m, self.shaft_up_m], axis=-1)
        return np.concatenate([drop, nodes, numerator.reshape(2 * count, count + 1)])

    @cached_property
    def straight_weight_m3(self) -> Array:
        """R_s² × length on straight pieces, 0 on tapers, shape (S,) [m³]"""
        weight = np.zeros(self.count)
        straight = self.straight_pieces
        weight[straight] = self.shaft0_m[straight] ** 2 * self.length_m[straight]
        return weight

    @cached_property
    def taper_reach(self) -> Array:
        """Length / (min(R_c² − R_s²) · PANEL_GROWTH) on tapers, 0 on straight pieces: times
        max|numerator of g| it is the panel count, shape (S,) [m/m² = 1/m]"""
        min_annulus = np.minimum(self.case0_m**2 - self.shaft0_m**2,
                                 self.case_up_m**2 - self.shaft_up_m**2)  # no interior minimum
        reach = self.length_m / (min_annulus * PANEL_GROWTH)
        reach[self.straight_pieces] = 0.0
        return reach

    def taper_quadrature(self, panels: bytes) -> TaperQuadrature:
        """Quadrature nodes for the tapers; ``panels`` holds the panel count bound at both ends
        of every piece, shape (S, 2) float64 (integral values) as bytes: the larger one is used
        (cached per geometry and bounds)."""
        cache: dict[bytes, TaperQuadrature] = self.__dict__.setdefault("_panels", {})
        found = cache.get(panels)
        if found is None:
            if len(cache) > 64:
                cache.clear()
            bounds = np.frombuffer(panels, dtype=np.float64).reshape(self.count, 2)
            counts = bounds[self.taper_pieces].max(axis=1).astype(np.int64)
            found = cache[panels] = _taper_quadrature(self, np.maximum(counts, 1).tolist())
        return found

    def local_lambdas(self, z: Array, piece: npt.NDArray[np.intp]) -> tuple[Array, Array]:
        """λ_c(z), λ_s(z) from the downstream end to local upstream distances z on the given
        pieces, so that ∫₀ᶻ g = a_c λ_c + a_s λ_s [-]."""
        u0 = self.case0_m[piece] - self.shaft0_m[piece]
        v0 = self.case0_m[piece] + self.shaft0_m[piece]
        cs, ss = self.case_slope[piece], self.shaft_slope[piece]
        lu, lv = log_integral(u0, cs - ss, z), log_integral(v0, cs + ss, z)
        return 0.5 * (lu + lv), 0.5 * (lu - lv)


def plug_kernel(geometry: Geometry) -> PlugKernel:
    """Compile the plug pieces of a geometry (outlet first)."""
    pieces = [s for s in reversed(geometry.sections) if s.kind == "plug"]
    return _kernel_from(pieces, geometry.outlet_m)


def _kernel_from(pieces: list[Section], outlet_m: float) -> PlugKernel:
    def col(values: list[float]) -> Array:
        return np.array(values, dtype=float)

    length = col([s.length_m for s in pieces])
    case0 = col([s.case1_m for s in pieces])
    shaft0 = col([s.shaft1_m for s in pieces])
    cs = col([s.case_slope for s in pieces])
    ss = col([s.shaft_slope for s in pieces])
    straight = (cs == 0.0) & (ss == 0.0)
    lu = log_integral(case0 - shaft0, cs - ss, length)
    lv = log_integral(case0 + shaft0, cs + ss, length)
    return PlugKernel(
        x_down_m=col([s.x1_m for s in pieces]), length_m=length, case0_m=case0, shaft0_m=shaft0,
        case_up_m=col([s.case0_m for s in pieces]), shaft_up_m=col([s.shaft0_m for s in pieces]),
        case_slope=cs, shaft_slope=ss, lambda_c=0.5 * (lu + lv), lambda_s=0.5 * (lu - lv),
        straight_pieces=np.flatnonzero(straight), taper_pieces=np.flatnonzero(~straight),
        node_x_m=col([outlet_m, *(s.x0_m for s in pieces)]),
    )


def growth_coefficients(kernel: PlugKernel, mohr: MohrTerms, psi: FloatArray,
                        walker_case: FloatArray, walker_shaft: FloatArray) -> Array:
    """The coefficients c = (a_c of every piece, a_s) of Eq. 59's numerator, shape (S+1,) + B:
    g = (a_c R_c + a_s R_s)/(R_c² − R_s²) on each piece [-].

    a_c = 2 D_c (𝒜 tan α + ℬ) − 2 tan α and a_s = 2 D_s ψ_w, with 𝒜, ℬ of Eqs. 57, 58 over
    their common denominator d = 1 + sin φ_i cos(ω − φ_w − 2α):
    a_c = [2 D_c ((1 − sin φ_i cos(ω − φ_w)) tan α + sin φ_i sin(ω − φ_w)) − 2 tan α d] / d.
    With d = 1 + sin φ_i cos(ω − φ_w) cos 2α + sin φ_i sin(ω − φ_w) sin 2α both numerator and d
    are linear in six per-scene numbers, so c is one product with a per-geometry matrix
    (:attr:`PlugKernel.growth_matrix`) and one division. ``mohr``
    (:func:`~model.feedstock.mohr_terms`), ψ_w and the Walker factors have the batch shape B
    (``()`` for one scene, ``(N,)`` for N); per-piece arrays put the pieces first, so that
    reductions over pieces run along contiguous rows.

    >>> from model.demo import demo_geometry
    >>> from model.feedstock import mohr_terms, taper_coefficients
    >>> kernel = plug_kernel(demo_geometry())
    >>> c = growth_coefficients(kernel, mohr_terms(0.38, 0.87), 0.1, 1.0, 1.0)
    >>> bool(abs(c[0] - 2 * taper_coefficients(0.38, 0.87, 0.0)[1]) < 1e-15)  # α = 0: 2 ℬ
    True
    """
    two_dc = 2.0 * walker_case
    terms = (two_dc * mohr.radial, two_dc * mohr.shear, mohr.axial - 1.0, mohr.shear,
             2.0 * walker_shaft * psi)
    if isinstance(mohr.shear, float):
        per_scene = np.array([*terms, 1.0])
    else:  # a batch: one row per term, written in place
        per_scene = np.empty((6, *np.shape(mohr.shear)))
        for row, term in zip(per_scene, (*terms, 1.0), strict=True):
            row[...] = term
    both = kernel.growth_matrix @ per_scene
    half = kernel.count + 1
    coefficients: Array = both[:half] / both[half:]
    return coefficients


class PlugSolution(NamedTuple):
    """Plug pressure per unit backpressure for scenes of batch shape B over one geometry.

    B is ``()`` for one scene and ``(N,)`` for N; per-piece arrays put the pieces first. All
    ``ln_*`` values are ln(σ̄/σ_out); multiply ``exp`` of them by the backpressure [Pa].
    """

    ln_nodes: Array
    """ln(σ̄/σ_out) at the outlet and at the upstream end of every piece, shape (S+1,) + B [-]"""
    ln_peak: FloatArray
    """Largest ln(σ̄/σ_out) over the plug, shape B [-]"""
    x_peak_m: FloatArray
    """Where the plug pressure peaks (the outlet when there is no plug), shape B [m]"""
    shaft_integral_m3: FloatArray
    """∫ R_s² σ̄/σ_out dx over the plug, shape B [m³]"""
    numerator: Array
    """g's numerator a_c R_c + a_s R_s at the (downstream, upstream) end of every piece, shape
    (S, 2) + B [m]"""
    node_ratio: Array
    """σ̄/σ_out = exp(ln_nodes) at the outlet and every piece's upstream end, shape (S+1,) + B
    [-]"""

    @property
    def falls_upstream(self) -> npt.NDArray[np.bool_]:
        """Whether g < 0 somewhere on each piece (the numerator is linear along it), shape
        (S,) + B"""
        falls: npt.NDArray[np.bool_] = np.minimum(self.numerator[:, 0], self.numerator[:, 1]) < 0.0
        return falls

    @property
    def ln_flight_end(self) -> FloatArray:
        """ln(σ̄/σ_out) at the end of the flights (the plug inlet), shape B [-]"""
        inlet: FloatArray = self.ln_nodes[-1]
        return inlet

    @property
    def flight_end_ratio(self) -> FloatArray:
        """σ̄/σ_out at the end of the flights, shape B [-]"""
        inlet: FloatArray = self.node_ratio[-1]
        return inlet


def any_true(mask: BoolArray) -> bool:
    """Whether any element of a boolean scalar or array is true (``ndarray.any`` costs ~3×
    ``count_nonzero`` on the small arrays of one scene).

    >>> any_true(np.array([False, True])), any_true(np.False_)
    (True, False)
    """
    return bool(mask) if isinstance(mask, bool | np.bool_) else bool(np.count_nonzero(mask))


def check_overflow(ln_peak: FloatArray, ln_backpressure_floor: FloatArray,
                   first_index: int = 0) -> None:
    """Refuse pressures a float cannot hold, before anything is exponentiated.

    ``ln_backpressure_floor`` is ln max(σ_out / 1 Pa, 1) [-], so both the result in pascals and
    the per-unit ratio stay within :data:`LN_PRESSURE_LIMIT`. Raises
    :class:`~model.errors.ModelRangeError` naming ``peak_pressure_pa`` (one scene) or
    ``peak_pressure_pa[i]`` (the first scene of a batch that overflows; ``first_index`` is the
    index of the batch's first scene in a larger one).

    >>> check_overflow(np.array([1.0, 650.0]), np.array([0.0, 60.0]))
    Traceback (most recent call last):
    ...
    model.errors.ModelRangeError: peak_pressure_pa[1]: ln(peak/backpressure) = 650: ...
    """
    over = ln_peak + ln_backpressure_floor > LN_PRESSURE_LIMIT
    if not any_true(over):
        return
    i = int(np.flatnonzero(over)[0])
    field = "peak_pressure_pa" if np.ndim(over) == 0 else f"peak_pressure_pa[{first_index + i}]"
    raise ModelRangeError(field, f"ln(peak/backpressure) = {np.ravel(ln_peak)[i]:.4g}: the "
                          "pressure overflows a float (a long plug at high friction is far "
                          "outside the model's range)")


def solve_plug_closed_form(kernel: PlugKernel, coefficients: Array,
                           ln_backpressure_floor: FloatArray = 0.0,
                           first_index: int = 0) -> PlugSolution:
    """Plug pressure and shaft integral by the closed form (see module docstring): Eqs. 40/59
    integrated exactly, Eq. 66's ∫ R_s² σ̄ dz exactly on straight pieces and by Gauss–Legendre
    panels on tapers. Valid wherever R_c > R_s (checked by :class:`~model.geometry.Geometry`).

    ``coefficients`` is c = (a_c of every piece, a_s) of :func:`growth_coefficients`, shape
    (S+1,) + B. The overflow check (:func:`check_overflow`) runs on the peak before any
    pressure is exponentiated.

    >>> from model.demo import demo_geometry
    >>> kernel = plug_kernel(demo_geometry())  # one straight piece: Eq. 42, σ̄ = σ_out e^(gL)
    >>> c = np.array([0.4, 0.2])
    >>> g = (0.4 * 0.0245 + 0.2 * 0.0159) / (0.0245**2 - 0.0159**2)
    >>> bool(abs(solve_plug_closed_form(kernel, c).ln_peak - g * 0.17) < 1e-13)
    True
    """
    count = kernel.count
    batch = coefficients.shape[1:]
    if count == 0:
        zero = 0.0 * coefficients[-1]
        return PlugSolution(0.0 * coefficients, zero, zero + kernel.node_x_m[0], zero,
                            np.zeros((0, 2, *batch)), 1.0 + 0.0 * coefficients)
    linear = kernel.linear @ coefficients
    straight_drop, ln_nodes = linear[:count], linear[count:2 * count + 1]
    # g's numerator a_c R_c + a_s R_s is linear along a piece: its ends bound it and give its
    # sign. On a straight piece a_c = 2 D_c ℬ ≥ 0 and a_s ≥ 0 (ω ≥ φ_w), so it never falls.
    numerator = linear[2 * count + 1:].reshape((count, 2, *batch))
    ln_peak, x_peak = _peak(kernel, ln_nodes, coefficients, numerator)
    check_overflow(ln_peak, ln_backpressure_floor, first_index)
    node_ratio = np.exp(ln_nodes)
    integral = _shaft_integral(kernel, node_ratio, straight_drop, coefficients, numerator)
    return PlugSolution(ln_nodes, ln_peak, x_peak, integral, numerator, node_ratio)


def _per_piece(values: npt.NDArray[_Item], like: Array) -> npt.NDArray[_Item]:
    """Per-piece geometry values (S,) shaped to broadcast against ``like``, shape (S,) + B."""
    return values.reshape(values.shape + (1,) * (like.ndim - 1))


def _peak(kernel: PlugKernel, ln_nodes: Array, coefficients: Array,
          numerator: Array) -> tuple[FloatArray, FloatArray]:
    """Maximum of ln σ̄ over the plug: at a node, or inside a piece where g falls through 0
    going upstream (g > 0 at the downstream end, < 0 at the upstream end).

    Without tapers g ≥ 0 everywhere (a_c = 2 D_c ℬ ≥ 0, a_s ≥ 0), so ln σ̄ never falls upstream
    and the plug inlet (the flight end) holds the maximum, ties included (g ≡ 0 at φ_w = 0)."""
    if not kernel.taper_pieces.size:
        ln_inlet: FloatArray = ln_nodes[-1]
        return ln_inlet, 0.0 * ln_inlet + kernel.node_x_m[-1]
    ln_peak, x_peak = ln_nodes.max(axis=0), kernel.node_x_m[ln_nodes.argmax(axis=0)]
    num_down = numerator[:, 0]
    crest = np.maximum(-num_down, numerator[:, 1]) < 0.0  # num_down > 0 > num_up
    if not any_true(crest):
        return ln_peak, x_peak
    a_c, a_s = coefficients[:-1], coefficients[-1]
    num_slope = a_c * _per_piece(kernel.case_slope, a_c) + a_s * _per_piece(kernel.shaft_slope,
                                                                             a_c)
    z_star = np.divide(-num_down, num_slope, out=np.zeros_like(num_down), where=crest)
    z_star = np.clip(z_star, 0.0, _per_piece(kernel.length_m, z_star))
    lc, ls = kernel.local_lambdas(z_star, _per_piece(kernel.piece_index, z_star))
    ln_star = np.where(crest, ln_nodes[:-1] + a_c * lc + a_s * ls, -np.inf)
    star = ln_star.argmax(axis=0)[None]
    ln_best = np.take_along_axis(ln_star, star, axis=0)[0]
    x_best = np.take_along_axis(_per_piece(kernel.x_down_m, z_star) - z_star, star, axis=0)[0]
    better = ln_best > ln_peak
    return np.where(better, ln_best, ln_peak), np.where(better, x_best, x_peak)


def _shaft_integral(kernel: PlugKernel, node_ratio: Array, straight_drop: Array,
                    coefficients: Array, numerator: Array) -> FloatArray:
    """∫ R_s² exp(ln σ̄) dz over every piece, summed: exact on straight pieces, GL on tapers."""
    total: FloatArray = 0.0
    if kernel.straight_pieces.size:
        # ∫₀ᴸ e^(G₀ + Δz/L) dz = L e^G₁ · exprel(−Δ), exact; Δ ≥ 0 on a straight piece (g ≥ 0),
        # so neither factor can overflow (e^G₁ ≤ e^peak, bounded by check_overflow). Tapers
        # have −Δ = 0 and weight 0 here.
        total = kernel.straight_weight_m3 @ (node_ratio[1:] * exprel(straight_drop))
    if kernel.taper_pieces.size:
        # |g| ≤ max|numerator| / min(u·v): the numerator is linear and u·v has no interior minimum
        bound = np.abs(numerator)
        if bound.ndim > 2:  # a batch: the panels must serve its worst scene
            bound = bound.max(axis=-1, initial=0.0)
        nodes = kernel.taper_quadrature(np.ceil(bound * kernel.taper_reach[:, None]).tobytes())
        total = total + nodes.weight_m3 @ np.exp(nodes.ln_matrix @ coefficients)
    return total


@dataclass(frozen=True)
class TaperQuadrature:
    """Gauss–Legendre nodes over the tapered plug pieces for one choice of panel counts."""

    ln_matrix: Array
    """ln σ̄/σ_out at the nodes = this @ c, shape (nodes, S+1) (see
    :meth:`PlugKernel.ln_matrix`) [-]"""
    weight_m3: Array
    """Quadrature weight × R_s² at each node [m³]"""


def _taper_quadrature(kernel: PlugKernel, panels: list[int]) -> TaperQuadrature:
    t, w = gauss_legendre(GAUSS_ORDER)
    zs, ws, ps = [], [], []
    for p, count in zip(kernel.taper_pieces, panels, strict=True):
        edges = np.linspace(0.0, kernel.length_m[p], count + 1)
        width = np.diff(edges)
        zs.append((edges[:-1, None] + width[:, None] * t).ravel())
        ws.append((width[:, None] * w).ravel())
        ps.append(np.full(count * t.size, p))
    z, weight, piece = np.concatenate(zs), np.concatenate(ws), np.concatenate(ps)
    rs = kernel.shaft0_m[piece] + kernel.shaft_slope[piece] * z
    return TaperQuadrature(kernel.ln_matrix(piece, *kernel.local_lambdas(z, piece)),
                           weight * rs * rs)


def plug_grid(kernel: PlugKernel, x_m: Array) -> Array:
    """The matrix that gives ln σ̄/σ_out at plug positions x [m] from the coefficients
    c = (a_c, a_s): ln = it @ c, shape (len(x), S+1) (see :meth:`PlugKernel.ln_matrix`)."""
    if kernel.count == 0:
        return np.zeros((0, 1))
    x_up = kernel.x_down_m - kernel.length_m
    # pieces run outlet-first, so x_up falls with the index: the first piece with x_up ≤ x holds x
    piece = np.clip(np.searchsorted(-x_up, -x_m, side="left"), 0, kernel.count - 1)
    z = np.clip(kernel.x_down_m[piece] - x_m, 0.0, kernel.length_m[piece])
    return kernel.ln_matrix(piece, *kernel.local_lambdas(z, piece))


# ---------------------------------------------------------------------------- ODE cross-check


@dataclass(frozen=True)
class OdeOptions:
    """Settings of the scipy cross-check integrator."""

    method: str = "DOP853"
    """Any ``scipy.integrate.solve_ivp`` method name"""
    rtol: float = 1e-10
    """Relative tolerance [-]"""
    atol: float = 1e-14
    """Absolute tolerance on ln σ̄ [-] and on the torque integrals ∫R_s² σ̄/σ_out dx [m³]
    (typically 1e-5 to 1e-3 m³, so 1e-14 is far below rtol)"""
    max_evaluations: int = 200_000
    """Right-hand-side evaluations allowed before the integrator is declared failed"""


class _Budget:
    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.used = 0

    def spend(self) -> None:
        self.used += 1
        if self.used > self.limit:
            raise ModelIntegrationError(
                f"ODE integrator exceeded {self.limit} right-hand-side evaluations "
                f"(raise OdeOptions.max_evaluations or loosen rtol)")


def solve_plug_ode(kernel: PlugKernel, a_c: Array, a_s: float, options: OdeOptions,
                   x_eval_m: Array) -> tuple[PlugSolution, Array]:
    """Integrate d(ln σ̄)/dz = g and d(∫R_s² σ̄)/dz = R_s² σ̄ with scipy, piece by piece.

    One scene only (batch shape ``()``: ``a_c`` of shape (S,), ``a_s`` a float). Returns the
    solution and ln σ̄ at ``x_eval_m`` (plug positions). Raises
    :class:`~model.errors.ModelIntegrationError` when scipy fails or the evaluation budget runs
    out.
    """
    budget = _Budget(options.max_evaluations)
    ac, as_ = a_c, float(a_s)
    ln_nodes, integral, numerator = [0.0], 0.0, []
    ln_eval = np.full(x_eval_m.size, np.nan)
    ln_peak, x_peak = 0.0, float(kernel.node_x_m[0])
    for p in range(kernel.count):
        rc0, rs0 = kernel.case0_m[p], kernel.shaft0_m[p]
        cs, ss, length, a = kernel.case_slope[p], kernel.shaft_slope[p], kernel.length_m[p], ac[p]

        def rhs(z: float, y: Array, rc0: float = rc0, rs0: float = rs0, cs: float = cs,
                ss: float = ss, a: float = a) -> list[float]:
            budget.spend()
            rc, rs = rc0 + cs * z, rs0 + ss * z
            return [(a * rc + as_ * rs) / (rc * rc - rs * rs), rs * rs * math.exp(y[0])]

        mask = (x_eval_m <= kernel.x_down_m[p]) & (x_eval_m >= kernel.x_down_m[p] - length)
        z_eval = np.sort(kernel.x_down_m[p] - x_eval_m[mask])
        sol = solve_ivp(rhs, (0.0, length), [ln_nodes[-1], integral], method=options.method,
                        rtol=options.rtol, atol=options.atol, t_eval=z_eval, dense_output=True)
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            raise ModelIntegrationError(f"ODE integrator ({options.method}) failed on plug piece "
                                        f"{p}: {sol.message}")
        order = np.argsort(kernel.x_down_m[p] - x_eval_m[mask])
        ln_eval[np.flatnonzero(mask)[order]] = sol.y[0]
        num_down, num_up = a * rc0 + as_ * rs0, a * (rc0 + cs * length) + as_ * (rs0 + ss * length)
        end = sol.sol(length)
        for z in _candidates(length, num_down, num_up):
            value = float(sol.sol(z)[0])
            if value > ln_peak:
                ln_peak, x_peak = value, float(kernel.x_down_m[p] - z)
        ln_nodes.append(float(end[0]))
        integral = float(end[1])
        numerator.append((num_down, num_up))
    nodes = np.array(ln_nodes)
    solution = PlugSolution(nodes, ln_peak, x_peak, integral,
                            np.array(numerator).reshape(kernel.count, 2), np.exp(nodes))
    return solution, ln_eval


def _candidates(length: float, num_down: float, num_up: float) -> list[float]:
    """Where ln σ̄ may peak on a piece: its upstream end, or where g's numerator crosses 0."""
    points = [length]
    if num_down * num_up < 0:
        points.append(length * num_down / (num_down - num_up))
    return points
