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

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp

from model.errors import ModelIntegrationError, ModelRangeError
from model.geometry import Geometry, Section

Array = npt.NDArray[np.float64]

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

    Arrays have one entry per plug piece. Slopes are per metre upstream.
    """

    x_down_m: Array
    """Downstream end of each piece [m]"""
    length_m: Array
    """Axial length of each piece [m]"""
    case0_m: Array
    """Case radius at the downstream end [m]"""
    shaft0_m: Array
    """Shaft radius at the downstream end [m]"""
    case_slope: Array
    """tan α: case-radius growth upstream [-]"""
    shaft_slope: Array
    """Shaft-radius growth upstream [-]"""
    lambda_c: Array
    """½(Λ_u + Λ_v) = ∫ R_c/(R_c² − R_s²) dz over the whole piece: ∫g = a_c λ_c + a_s λ_s [-]"""
    lambda_s: Array
    """½(Λ_u − Λ_v) = ∫ R_s/(R_c² − R_s²) dz over the whole piece [-]"""
    case_ends_m: Array
    """Case radius at the (downstream, upstream) ends, shape (S, 2) [m]"""
    shaft_ends_m: Array
    """Shaft radius at the (downstream, upstream) ends, shape (S, 2) [m]"""
    straight_pieces: npt.NDArray[np.intp]
    """Indices of pieces with constant radii (Eq. 42; exact torque integral)"""
    taper_pieces: npt.NDArray[np.intp]
    """Indices of the other pieces"""

    node_x_m: Array
    """x of the outlet and of each piece's upstream end, shape (S+1,) [m]"""

    @cached_property
    def min_annulus_m2(self) -> Array:
        """Smallest R_c² − R_s² on each piece (at an end: it has no interior minimum) [m²]"""
        smallest: Array = self.annulus_ends_m2.min(axis=1)
        return smallest

    @cached_property
    def straight_weight_m3(self) -> Array:
        """R_s² × length of each straight piece [m³]"""
        straight = self.straight_pieces
        return self.shaft0_m[straight] ** 2 * self.length_m[straight]

    @cached_property
    def taper_reach(self) -> Array:
        """Length / (min(R_c² − R_s²) · PANEL_GROWTH) per taper: × max|numerator| = panels [-]"""
        tapers = self.taper_pieces
        return self.length_m[tapers] / (self.min_annulus_m2[tapers] * PANEL_GROWTH)

    def taper_quadrature(self, panels: bytes) -> TaperQuadrature:
        """Quadrature nodes for the tapers, ``panels`` the int64 panel counts as bytes
        (cached per geometry)."""
        cache: dict[bytes, TaperQuadrature] = self.__dict__.setdefault("_panels", {})
        if panels not in cache:
            if len(cache) > 64:
                cache.clear()
            counts = np.frombuffer(panels, dtype=np.int64).tolist()
            cache[panels] = _taper_quadrature(self, counts)
        return cache[panels]

    @cached_property
    def end_radii_m(self) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """((R_c down, R_c up), (R_s down, R_s up)) per piece, as floats [m]"""
        return [((float(c[0]), float(c[1])), (float(s[0]), float(s[1])))
                for c, s in zip(self.case_ends_m, self.shaft_ends_m, strict=True)]

    @cached_property
    def alpha_deg(self) -> list[float]:
        """Case half-angle of each piece, as floats [deg]"""
        return [float(a) for a in np.degrees(self.alpha_rad)]

    @property
    def count(self) -> int:
        return int(self.length_m.size)

    @property
    def annulus_ends_m2(self) -> Array:
        """R_c² − R_s² at both ends of every piece, shape (S, 2) [m²]"""
        return self.case_ends_m**2 - self.shaft_ends_m**2

    @cached_property
    def alpha_rad(self) -> Array:
        """Case half-angle α of each piece [rad]"""
        return np.arctan(self.case_slope)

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
    return _kernel_from(pieces)


def _kernel_from(pieces: list[Section]) -> PlugKernel:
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
        case_slope=cs, shaft_slope=ss, lambda_c=0.5 * (lu + lv), lambda_s=0.5 * (lu - lv),
        case_ends_m=np.array([[s.case1_m, s.case0_m] for s in pieces]).reshape(-1, 2),
        shaft_ends_m=np.array([[s.shaft1_m, s.shaft0_m] for s in pieces]).reshape(-1, 2),
        straight_pieces=np.flatnonzero(straight), taper_pieces=np.flatnonzero(~straight),
        node_x_m=col([pieces[0].x1_m, *(s.x0_m for s in pieces)] if pieces else []),
    )


def growth_coefficients(
    kernel: PlugKernel, psi: Array, script_a: Array, script_b: Array,
    walker_case: Array, walker_shaft: Array,
) -> tuple[Array, Array]:
    """Numerator coefficients a_c, a_s of Eq. 59 per scene and piece, shapes (N, S) and (N, 1).

    ``psi`` is ψ_w with shape (N, 1); ``script_a``/``script_b`` are 𝒜, ℬ with shape (N, S)
    (they depend on each piece's α); Walker factors have shape (N, 1).
    """
    tan_alpha = kernel.case_slope[None, :]
    a_c = 2.0 * walker_case * (script_a * tan_alpha + script_b) - 2.0 * tan_alpha
    return a_c, 2.0 * walker_shaft * psi


@dataclass(frozen=True)
class PlugSolution:
    """Plug pressure per unit backpressure for N scenes over one geometry.

    All ``ln_*`` values are ln(σ̄/σ_out); multiply ``exp`` of them by the backpressure [Pa].
    """

    ln_nodes: Array
    """ln(σ̄/σ_out) at the outlet and at the upstream end of every piece, shape (N, S+1) [-]"""
    ln_peak: Array
    """Largest ln(σ̄/σ_out) over the plug, shape (N,) [-]"""
    x_peak_m: Array
    """Where the plug pressure peaks, shape (N,) [m]"""
    shaft_integral_m3: Array
    """∫ R_s² σ̄/σ_out dx over the plug, shape (N,) [m³]"""
    falls_upstream: npt.NDArray[np.bool_]
    """Whether g < 0 somewhere on each piece, shape (N, S)"""

    @property
    def ln_flight_end(self) -> Array:
        """ln(σ̄/σ_out) at the end of the flights (the plug inlet), shape (N,) [-]"""
        return self.ln_nodes[:, -1]


def solve_plug_closed_form(kernel: PlugKernel, a_c: Array, a_s: Array) -> PlugSolution:
    """Plug pressure and shaft integral by the closed form (see module docstring)."""
    n = a_c.shape[0]
    if kernel.count == 0:
        zeros = np.zeros(n)
        return PlugSolution(np.zeros((n, 1)), zeros, np.full(n, np.nan), zeros,
                            np.zeros((n, 0), dtype=bool))
    ln_piece = a_c * kernel.lambda_c + a_s * kernel.lambda_s
    ln_nodes = np.zeros((n, kernel.count + 1))
    np.cumsum(ln_piece, axis=1, out=ln_nodes[:, 1:])
    num_down = a_c * kernel.case0_m + a_s * kernel.shaft0_m
    num_slope = a_c * kernel.case_slope + a_s * kernel.shaft_slope
    num_up = num_down + num_slope * kernel.length_m
    ln_peak, x_peak = _peak(kernel, ln_nodes, a_c, a_s, num_down, num_slope)
    _check_range(ln_peak)
    integral = _shaft_integral(kernel, ln_nodes, ln_piece, a_c, a_s, num_down, num_up)
    return PlugSolution(ln_nodes, ln_peak, x_peak, integral, (num_down < 0) | (num_up < 0))


def _check_range(ln_peak: Array) -> None:
    """Refuse pressures a float cannot hold, before anything is exponentiated."""
    over = ln_peak > LN_PRESSURE_LIMIT
    if over.any():
        i = int(np.flatnonzero(over)[0])
        field = "peak_pressure_pa" if ln_peak.size == 1 else f"peak_pressure_pa[{i}]"
        raise ModelRangeError(field, f"ln(peak/backpressure) = {ln_peak[i]:.4g}: the pressure "
                              "overflows a float (a long plug at high friction is far outside "
                              "the model's range)")


def _peak(kernel: PlugKernel, ln_nodes: Array, a_c: Array, a_s: Array,
          num_down: Array, num_slope: Array) -> tuple[Array, Array]:
    """Maximum of ln σ̄ over the plug: at a node, or where g's linear numerator crosses 0."""
    n = ln_nodes.shape[0]
    rows = np.arange(n)
    best = np.argmax(ln_nodes, axis=1)
    ln_peak, x_peak = ln_nodes[rows, best], kernel.node_x_m[best]
    z_star = np.divide(-num_down, num_slope, out=np.zeros_like(num_down), where=num_slope != 0.0)
    inside = (z_star > 0.0) & (z_star < kernel.length_m)
    if not inside.any():
        return ln_peak, x_peak
    z_star = np.where(inside, z_star, 0.0)
    pieces = np.broadcast_to(np.arange(kernel.count), z_star.shape)
    lc, ls = kernel.local_lambdas(z_star, pieces)
    ln_star = np.where(inside, ln_nodes[:, :-1] + a_c * lc + a_s * ls, -np.inf)
    star = np.argmax(ln_star, axis=1)
    ln_best_star = ln_star[rows, star]
    better = ln_best_star > ln_peak
    return (np.where(better, ln_best_star, ln_peak),
            np.where(better, kernel.x_down_m[star] - z_star[rows, star], x_peak))


def _shaft_integral(kernel: PlugKernel, ln_nodes: Array, ln_piece: Array, a_c: Array,
                    a_s: Array, num_down: Array, num_up: Array) -> Array:
    """∫ R_s² exp(ln σ̄) dz over every piece, summed: exact on straight pieces, GL on tapers."""
    total = np.zeros(ln_nodes.shape[0])
    straight = kernel.straight_pieces
    if straight.size:
        growth = ln_piece[:, straight]
        factor = np.ones_like(growth)
        np.divide(np.expm1(growth), growth, out=factor, where=growth != 0.0)
        total += (np.exp(ln_nodes[:, straight]) * factor) @ kernel.straight_weight_m3
    tapers = kernel.taper_pieces
    if tapers.size:
        # |g| ≤ max|numerator| / min(u·v): the numerator is linear and u·v has no interior minimum
        numerator = np.abs(np.concatenate([num_down[:, tapers], num_up[:, tapers]]))
        panels = np.ceil(numerator.max(axis=0) * kernel.taper_reach).astype(np.int64)
        nodes = kernel.taper_quadrature(np.maximum(panels, 1).tobytes())
        p = nodes.piece
        ln_q = ln_nodes[:, p] + a_c[:, p] * nodes.lambda_c + a_s * nodes.lambda_s
        total += np.exp(ln_q) @ nodes.weight_m3
    return total


@dataclass(frozen=True)
class TaperQuadrature:
    """Gauss–Legendre nodes over the tapered plug pieces for one choice of panel counts."""

    piece: npt.NDArray[np.intp]
    """Piece of each node"""
    lambda_c: Array
    """λ_c from the piece's downstream end to each node [-]"""
    lambda_s: Array
    """λ_s from the piece's downstream end to each node [-]"""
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
    lc, ls = kernel.local_lambdas(z, piece)
    rs = kernel.shaft0_m[piece] + kernel.shaft_slope[piece] * z
    return TaperQuadrature(piece, lc, ls, weight * rs * rs)


@dataclass(frozen=True)
class PlugGrid:
    """Geometry-only data to evaluate ln σ̄ at fixed plug positions (a profile grid)."""

    piece: npt.NDArray[np.intp]
    """Plug piece holding each position"""
    lambda_c: Array
    """λ_c from the piece's downstream end to each position [-]"""
    lambda_s: Array
    """λ_s from the piece's downstream end to each position [-]"""


def plug_grid(kernel: PlugKernel, x_m: Array) -> PlugGrid:
    """Locate plug positions x [m] on their pieces and precompute their Λ integrals."""
    if kernel.count == 0:
        empty = np.zeros(0)
        return PlugGrid(np.zeros(0, dtype=np.intp), empty, empty)
    x_up = kernel.x_down_m - kernel.length_m
    # pieces run outlet-first, so x_up falls with the index: the first piece with x_up ≤ x holds x
    piece = np.clip(np.searchsorted(-x_up, -x_m, side="left"), 0, kernel.count - 1)
    z = np.clip(kernel.x_down_m[piece] - x_m, 0.0, kernel.length_m[piece])
    return PlugGrid(piece, *kernel.local_lambdas(z, piece))


def ln_pressure_at(grid: PlugGrid, solution: PlugSolution, a_c: Array, a_s: Array) -> Array:
    """ln(σ̄/σ_out) at the grid's positions for every scene, shape (N, len(grid))."""
    p = grid.piece
    return solution.ln_nodes[:, p] + a_c[:, p] * grid.lambda_c + a_s * grid.lambda_s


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


def solve_plug_ode(kernel: PlugKernel, a_c: Array, a_s: Array, options: OdeOptions,
                   x_eval_m: Array) -> tuple[PlugSolution, Array]:
    """Integrate d(ln σ̄)/dz = g and d(∫R_s² σ̄)/dz = R_s² σ̄ with scipy, piece by piece.

    One scene only (N = 1). Returns the solution and ln σ̄ at ``x_eval_m`` (plug positions).
    Raises :class:`~model.errors.ModelIntegrationError` when scipy fails or the evaluation
    budget runs out.
    """
    budget = _Budget(options.max_evaluations)
    ac, as_ = a_c[0], float(a_s[0, 0])
    ln_nodes, integral, falls = [0.0], 0.0, []
    ln_eval = np.full(x_eval_m.size, np.nan)
    ln_peak, x_peak = 0.0, float(kernel.x_down_m[0]) if kernel.count else math.nan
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
        falls.append(bool(num_down < 0 or num_up < 0))
    solution = PlugSolution(np.array([ln_nodes]), np.array([ln_peak]), np.array([x_peak]),
                            np.array([integral]), np.array([falls], dtype=bool))
    return solution, ln_eval


def _candidates(length: float, num_down: float, num_up: float) -> list[float]:
    """Where ln σ̄ may peak on a piece: its upstream end, or where g's numerator crosses 0."""
    points = [length]
    if num_down * num_up < 0:
        points.append(length * num_down / (num_down - num_up))
    return points
