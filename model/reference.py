"""A slow, independent, high-precision evaluation of the same equations (mpmath).

It shares no numerics with :mod:`model.chain`: the growth rate g of Eqs. 42/59 is integrated by
adaptive mpmath quadrature (no closed form, no Λ integrals), and the torques of Eqs. 66 and 73
by nested quadrature, all at :data:`DIGITS` significant digits. It exists to check the fast
methods (tests, ``bench/model_bench.py``), not for production use: one scene takes about a
second.

>>> from model.demo import demo_scene
>>> ref = reference_evaluate(demo_scene(), digits=20)
>>> round(ref.peak_pressure_pa / 273000.0, 6)
8.6399
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import mpmath

from model.chain import Scene

DIGITS = 30
"""Working precision [significant digits]"""


@dataclass(frozen=True)
class ReferenceResult:
    """High-precision results, rounded to float at the end."""

    peak_pressure_pa: float
    """Largest pressure [Pa]"""
    flight_end_pressure_pa: float
    """Pressure at the end of the flights [Pa]"""
    plug_torque_nm: float
    """Plug torque, Eq. 66 integrated [N·m]"""
    screw_torque_nm: float
    """Screw-section torque, Eq. 73 integrated from the scene's screw start (Eq. 63) [N·m]"""

    @property
    def total_torque_nm(self) -> float:
        """Total torque [N·m]"""
        return self.plug_torque_nm + self.screw_torque_nm


def reference_evaluate(scene: Scene, digits: int = DIGITS) -> ReferenceResult:
    """Evaluate ``scene`` by adaptive quadrature at ``digits`` significant digits."""
    with mpmath.workdps(digits):
        return _evaluate(scene)


def _evaluate(scene: Scene) -> ReferenceResult:
    mp: Any = mpmath.mp
    g = scene.geometry
    xs = [mp.mpf(n.x_m) for n in g.nodes]
    rcs = [mp.mpf(n.case_radius_m) for n in g.nodes]
    rss = [mp.mpf(n.shaft_radius_m) for n in g.nodes]
    pitches = [mp.mpf(p) for p in g.pitches_m()]
    lh, lf, outlet = mp.mpf(g.hopper_end_m), mp.mpf(g.flight_end_m), xs[-1]

    def piece(x: Any) -> int:
        for i in range(len(xs) - 1):
            if x <= xs[i + 1]:
                return i
        return len(xs) - 2

    def interp(values: list[Any], x: Any, i: int | None = None) -> Any:
        i = piece(x) if i is None else i
        t = (x - xs[i]) / (xs[i + 1] - xs[i])
        return values[i] + t * (values[i + 1] - values[i])

    fs = scene.feedstock
    phi_i = mp.radians(mp.mpf(fs.internal_friction_angle_deg))
    phi_w = min(mp.radians(mp.mpf(fs.wall_friction_angle_deg)), phi_i)
    omega = mp.asin(min(mp.sin(phi_w) / mp.sin(phi_i), mp.mpf(1)))
    s = mp.sin(phi_i)
    psi = mp.tan(phi_w) * (1 - s * mp.cos(omega - phi_w)) / (1 + s * mp.cos(omega - phi_w))
    dc, ds = mp.mpf(fs.walker_case), mp.mpf(fs.walker_shaft)
    mu = mp.tan(phi_w)

    def growth(x: Any, i: int) -> Any:
        """g of Eq. 59 (Eq. 42 on straight pieces) at x on node piece i, per metre upstream."""
        tan_a = (rcs[i] - rcs[i + 1]) / (xs[i + 1] - xs[i])
        rc, rs = interp(rcs, x, i), interp(rss, x, i)
        if tan_a == 0:
            return 2 * psi * (dc * rc + ds * rs) / (rc**2 - rs**2)
        alpha = mp.atan(tan_a)
        den = 1 + s * mp.cos(omega - phi_w - 2 * alpha)
        a = (1 - s * mp.cos(omega - phi_w)) / den
        b = s * mp.sin(omega - phi_w) / den
        numerator = dc * a * rc * tan_a + dc * b * rc + ds * psi * rs - rc * tan_a
        return 2 * numerator / (rc**2 - rs**2)

    plug_breaks = [lf, *[x for x in xs if lf < x < outlet], outlet]
    spans = [(lo, hi, piece((lo + hi) / 2)) for lo, hi in itertools.pairwise(plug_breaks)]

    def ln_ratio(x: Any) -> Any:
        """ln(σ(x)/σ_out) = ∫ₓᴸ g dx', piece by piece."""
        total = mp.mpf(0)
        for lo, hi, i in spans:
            if hi > x:
                total += mp.quad(lambda t, i=i: growth(t, i), [max(lo, x), hi])
        return total

    sigma = mp.mpf(scene.backpressure_pa)
    ln_fe = ln_ratio(lf)
    candidates = [ln_ratio(b) for b in plug_breaks]
    for lo, hi, i in spans:
        if growth(lo, i) * growth(hi, i) < 0:
            root = mp.findroot(lambda t, i=i: growth(t, i), (lo, hi), solver="bisect")
            candidates.append(ln_ratio(root))
    ln_peak = max(candidates)
    plug_torque = mp.mpf(0)
    # mpmath's quadrature judges convergence by absolute error: scale R_s² to order one, or a
    # near-zero shaft (R_s ~ 1e-30 m) would "converge" before it is accurate
    scale = max([interp(rss, x, i) for lo, hi, i in spans for x in (lo, hi)] or [mp.mpf(1)])
    scale = scale if scale > 0 else mp.mpf(1)
    for lo, hi, i in spans:
        plug_torque += 2 * mp.pi * mu * sigma * scale**2 * mp.quad(
            lambda x, i=i: (interp(rss, x, i) / scale) ** 2 * mp.exp(ln_ratio(x)), [lo, hi])
    k_t = 1 if scene.trailing_flight else 0
    e = mp.mpf(g.flight_thickness_m)

    def screw_dt_dx(x: Any) -> Any:
        rc, rs, p = interp(rcs, x), interp(rss, x), interp(pitches, x)
        r_mean = (rc + rs) / 2
        phi_h = mp.atan(p / (2 * mp.pi * r_mean))
        w = p * mp.cos(phi_h) - e
        shape = ((x - lh) / (lf - lh)) ** 2
        return shape / mp.sin(phi_h) * ((1 + k_t) * (rc - rs) * mp.cos(phi_h) * r_mean
                                        + w * mp.cos(phi_h) ** 2 * rs)

    screw_breaks = [lh, *[x for x in xs if lh < x < lf], lf]
    p_fe = sigma * mp.exp(ln_fe)
    p_max = p_fe if scene.screw_start == "flight_end" else sigma * mp.exp(ln_peak)
    screw_torque = mu * p_max * mp.quad(screw_dt_dx, screw_breaks)
    return ReferenceResult(float(sigma * mp.exp(ln_peak)), float(p_fe), float(plug_torque),
                           float(screw_torque))
