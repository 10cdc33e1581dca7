"""Warnings: one detection (bit flags, for one scene or a batch) and one message builder.

:func:`geometry_flags` and :func:`scene_flags` detect the conditions of ``docs/model.md``'s
failure-regime table as bits of :data:`WarningCode.ALL` (see :func:`warning_bit`);
:func:`describe` turns the bits of one scene into :class:`~model.errors.ModelWarning` messages.
A batch returns the bits (``BatchResult.warning_flags``), a single result the messages, so both
always agree.

>>> from model.demo import demo_geometry
>>> geometry_flags(demo_geometry())
0
>>> describe(warning_bit(WarningCode.NO_PLUG), WarningFacts(demo_geometry()))[0].code
'NO_PLUG'
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from model.errors import ModelWarning, WarningCode
from model.geometry import NARROW_ANNULUS_RATIO, STEEP_TAPER_DEG, Geometry
from model.plug import BoolArray, FloatArray, PlugKernel, PlugSolution

EXTREME_GROWTH_RATIO = 1e3
"""Peak/backpressure ratio above which the result carries an ``EXTREME_GROWTH`` warning [-]"""
PEAK_TOLERANCE = 1e-12
"""Margin, relative to 1 + |ln(peak/backpressure)|, by which ln(peak) must exceed ln(flight-end
pressure) to count as a peak away from the flight end [-]: below it the two starts of the
screw section agree to about 1e-12"""
_LN_EXTREME = math.log(EXTREME_GROWTH_RATIO)


def warning_bit(code: str) -> int:
    """The bit of a warning bitmask (``BatchResult.warning_flags``) that stands for ``code``.

    >>> warning_bit(WarningCode.WALL_FRICTION_CAPPED)
    1
    """
    return 1 << WarningCode.ALL.index(code)


_CAPPED = warning_bit(WarningCode.WALL_FRICTION_CAPPED)
_FALLS = warning_bit(WarningCode.PRESSURE_FALLS_UPSTREAM)
_OFF_END = warning_bit(WarningCode.PEAK_NOT_AT_FLIGHT_END)
_EXTREME = warning_bit(WarningCode.EXTREME_GROWTH)


# ------------------------------------------------------------------------------ detection


def _narrow_nodes(geometry: Geometry) -> list[float]:
    return [n.x_m for n in geometry.nodes
            if (n.case_radius_m - n.shaft_radius_m) < NARROW_ANNULUS_RATIO * n.case_radius_m]


def _steep_sections(geometry: Geometry) -> list[tuple[float, float]]:
    steep = math.tan(math.radians(STEEP_TAPER_DEG))
    return [(s.x0_m, s.x1_m) for s in geometry.sections
            if max(abs(s.case_slope), abs(s.shaft_slope)) > steep]


def geometry_flags(geometry: Geometry) -> int:
    """Bits of the warnings that follow from the geometry alone."""
    tests = ((geometry.plug_length_m == 0.0, WarningCode.NO_PLUG),
             (bool(_narrow_nodes(geometry)), WarningCode.NARROW_ANNULUS),
             (bool(_steep_sections(geometry)), WarningCode.STEEP_TAPER),
             (any(s.kind == "plug" and s.shaft_slope != 0.0 for s in geometry.sections),
              WarningCode.SHAFT_TAPER_IN_PLUG))
    return sum(warning_bit(code) for hit, code in tests if hit)


def peak_off_flight_end(ln_peak: FloatArray, ln_flight_end: FloatArray) -> BoolArray:
    """Whether the plug pressure peaks away from the flight end (beyond :data:`PEAK_TOLERANCE`),
    shape of the inputs (with a plug: without one both are 0)."""
    off: BoolArray = ln_peak - ln_flight_end > PEAK_TOLERANCE * (1.0 + np.abs(ln_peak))
    return off


def scene_flags(capped: BoolArray, solution: PlugSolution) -> npt.NDArray[np.int64]:
    """Bits of the warnings that depend on the scene, batch shape of ``capped`` (φ_w > φ_i)."""
    ln_peak = solution.ln_peak
    tests = (capped, solution.falls_upstream.any(axis=0),
             peak_off_flight_end(ln_peak, solution.ln_flight_end), ln_peak > _LN_EXTREME)
    flags: npt.NDArray[np.int64] = np.zeros(np.shape(ln_peak), dtype=np.int64)
    for hit, bit in zip(tests, (_CAPPED, _FALLS, _OFF_END, _EXTREME), strict=True):
        flags = flags | np.multiply(hit, bit)
    return flags


# -------------------------------------------------------------------------------- messages


class WarningFacts(NamedTuple):
    """What the messages of one scene say; the scene's fields are unused for geometry bits."""

    geometry: Geometry
    """The scene's geometry"""
    kernel: PlugKernel | None = None
    """Its compiled plug"""
    wall_friction_angle_deg: float = math.nan
    """Wall friction angle φ_w as given [deg]"""
    internal_friction_angle_deg: float = math.nan
    """Internal friction angle φ_i [deg]"""
    falls_upstream: tuple[bool, ...] = ()
    """Whether g < 0 on each plug piece, outlet first"""
    peak_x_m: float = math.nan
    """Where the pressure peaks [m]"""
    ln_peak: float = 0.0
    """ln(peak / backpressure) [-]"""
    ln_flight_end: float = 0.0
    """ln(flight-end pressure / backpressure) [-]"""
    screw_start: str = "flight_end"
    """Which pressure the screw section started from (``flight_end`` or ``peak``)"""


def _no_plug(_: WarningFacts) -> str:
    return ("the flights end at the outlet: no plug seals the reactor, so the pressure peak is "
            "the backpressure")


def _narrow(facts: WarningFacts) -> str:
    return (f"annulus gap below {NARROW_ANNULUS_RATIO:.0%} of the case radius at x = "
            f"{_narrow_nodes(facts.geometry)[0]} m: growth scales as 1/gap, results are very "
            "sensitive to the radii")


def _steep(facts: WarningFacts) -> str:
    x0, x1 = _steep_sections(facts.geometry)[0]
    return (f"taper steeper than {STEEP_TAPER_DEG:.0f}° between x = {x0} and {x1} m: the slice "
            "balance (Eq. 48) is rough there")


def _shaft_taper(_: WarningFacts) -> str:
    return ("the shaft radius changes in the plug: Eq. 59 was derived for a constant shaft, so "
            "the shaft's inclination is not in the force balance")


def _capped(facts: WarningFacts) -> str:
    return (f"wall friction angle {facts.wall_friction_angle_deg}° exceeds the internal friction "
            f"angle {facts.internal_friction_angle_deg}° (Eq. 28 undefined): the material shears "
            "next to the wall, φ_w,eff = φ_i (Nedderman 1992)")


def _falls(facts: WarningFacts) -> str:
    kernel = facts.kernel
    assert kernel is not None
    spans = ", ".join(f"{kernel.x_down_m[p] - kernel.length_m[p]:.4g}-{kernel.x_down_m[p]:.4g}"
                      for p, falls in enumerate(facts.falls_upstream) if falls)
    return (f"on x = {spans} m the area term of Eq. 59 outweighs friction, so the predicted "
            "pressure falls upstream (the thesis' known failure, §7.1)")


def _off_end(facts: WarningFacts) -> str:
    gap = facts.ln_peak - facts.ln_flight_end
    if facts.screw_start == "peak":
        used = "the peak pressure (screw_start 'peak', thesis §5.1)"
        other = "the flight-end pressure (MODEL_NOTES)"
        change = math.expm1(-gap)
    else:
        used = "the flight-end pressure (screw_start 'flight_end', MODEL_NOTES)"
        other = "the peak pressure (thesis §5.1)"
        change = math.expm1(gap)
    return (f"the pressure peaks at x = {facts.peak_x_m:.4g} m, not at the end of the flights as "
            f"DEM shows; the screw section starts from {used}: starting from {other} would "
            f"change the screw-section torque by {100.0 * change:+.3g} %")


def _extreme(facts: WarningFacts) -> str:
    return (f"peak pressure is {math.exp(facts.ln_peak):.3g} × the backpressure: beyond any real "
            "plug's strength, the prediction means 'seizure', not a number")


_MESSAGES: dict[str, Callable[[WarningFacts], str]] = {
    WarningCode.NO_PLUG: _no_plug,
    WarningCode.NARROW_ANNULUS: _narrow,
    WarningCode.STEEP_TAPER: _steep,
    WarningCode.SHAFT_TAPER_IN_PLUG: _shaft_taper,
    WarningCode.WALL_FRICTION_CAPPED: _capped,
    WarningCode.PRESSURE_FALLS_UPSTREAM: _falls,
    WarningCode.PEAK_NOT_AT_FLIGHT_END: _off_end,
    WarningCode.EXTREME_GROWTH: _extreme,
}
"""Message of every code a bitmask can carry, in the order they are reported"""
_REPORTED = tuple((code, warning_bit(code), message) for code, message in _MESSAGES.items())


def describe(flags: int, facts: WarningFacts) -> tuple[ModelWarning, ...]:
    """The warnings whose bits are set in ``flags``, with messages from ``facts``."""
    return tuple(ModelWarning(code, message(facts)) for code, bit, message in _REPORTED
                 if flags & bit)
