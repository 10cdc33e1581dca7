"""Feeder geometry: a piecewise-linear axial profile of the case and shaft, and the screw.

One axial coordinate x [m] runs from the hopper inlet to the plug outlet (MODEL_NOTES.md):

=========  ==================  ==================================================
section    range               what happens
=========  ==================  ==================================================
hopper     x_0 ≤ x ≤ L_h       open inlet, pressure 0, torque 0 (< 5 %, DEM §4.2.1)
screw      L_h < x ≤ L_f       flights push the material; the case may converge
plug       L_f < x ≤ L         no flights; annulus between rotating shaft and case
=========  ==================  ==================================================

Validity (checked, each failure a :class:`~model.errors.ModelInputError` naming the field):
node x strictly increasing (a zero-length segment, i.e. a radial step, has no model), case
radius > shaft radius ≥ 0 everywhere, x_0 ≤ L_h < L_f ≤ L, pitch > 0, flight thickness ≥ 0,
channel width w = p cos φ̄_h − e > 0 over the flights, and no taper steeper than
:data:`MAX_TAPER_DEG`.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from model.errors import ModelInputError

MAX_TAPER_DEG = 60.0
"""Steepest case or shaft half-angle accepted [deg]: beyond it a 'taper' is a shoulder, whose
flow the slice balance of Eq. 48 does not describe."""
STEEP_TAPER_DEG = 30.0
"""Half-angle above which results carry a ``STEEP_TAPER`` warning [deg]: the slice model
assumes stresses uniform over the cross-section, which degrades on steep walls."""
FloatArray = float | npt.NDArray[np.float64]

NARROW_ANNULUS_RATIO = 0.05
"""Gap (R_c − R_s) / R_c below which results carry a ``NARROW_ANNULUS`` warning [-]: the
growth rate scales as 1/gap, so the prediction becomes very sensitive to the radii."""


@dataclass(frozen=True, slots=True)
class Node:
    """One point of the axial profile."""

    x_m: float
    """Axial position from the hopper inlet [m]"""
    case_radius_m: float
    """Inner radius of the case (barrel) [m]"""
    shaft_radius_m: float
    """Radius of the screw shaft (root) [m]"""


@dataclass(frozen=True, slots=True)
class Section:
    """One linear piece of the profile between two breakpoints, inside a single section."""

    kind: str
    """``"hopper"``, ``"screw"`` or ``"plug"``"""
    x0_m: float
    """Upstream end [m]"""
    x1_m: float
    """Downstream end [m]"""
    case0_m: float
    """Case radius at x0 [m]"""
    case1_m: float
    """Case radius at x1 [m]"""
    shaft0_m: float
    """Shaft radius at x0 [m]"""
    shaft1_m: float
    """Shaft radius at x1 [m]"""
    pitch0_m: float
    """Screw pitch at x0 [m]"""
    pitch1_m: float
    """Screw pitch at x1 [m]"""
    case_slope: float
    """tan α of the case: growth of the case radius per metre *upstream* [-]"""
    shaft_slope: float
    """Growth of the shaft radius per metre upstream [-]"""

    @property
    def length_m(self) -> float:
        """Axial length [m]"""
        return self.x1_m - self.x0_m


@dataclass(frozen=True)
class Geometry:
    """The feeder's geometry (thesis Figs. 5.2, 5.3 and 6.1).

    ``pitch_m`` is one value for a constant-pitch screw or one value per node for a variable
    pitch screw (linear between nodes). The plug runs from ``flight_end_m`` to the last node.

    >>> g = Geometry(nodes=(Node(0.0, 0.038, 0.016), Node(0.5, 0.038, 0.016)),
    ...              hopper_end_m=0.1, flight_end_m=0.3, pitch_m=0.05, flight_thickness_m=0.005)
    >>> [s.kind for s in g.sections]
    ['hopper', 'screw', 'plug']
    """

    nodes: tuple[Node, ...]
    """Profile nodes, x strictly increasing"""
    hopper_end_m: float
    """End of the open hopper, L_h [m]"""
    flight_end_m: float
    """End of the screw flights = start of the plug, L_f [m]"""
    pitch_m: float | tuple[float, ...]
    """Screw pitch, constant or per node [m]"""
    flight_thickness_m: float
    """Flight thickness e (single-start screw) [m]"""

    def __post_init__(self) -> None:
        object.__setattr__(self, "nodes", tuple(self.nodes))
        if not isinstance(self.pitch_m, int | float):
            object.__setattr__(self, "pitch_m", tuple(float(p) for p in self.pitch_m))
        _validate(self)

    def __hash__(self) -> int:
        # hashed on every evaluation (the compiled-geometry cache): computed once
        found: int | None = self.__dict__.get("_hash")
        if found is None:
            found = self.__dict__["_hash"] = hash((self.nodes, self.hopper_end_m,
                                                   self.flight_end_m, self.pitch_m,
                                                   self.flight_thickness_m))
        return found

    @property
    def outlet_m(self) -> float:
        """Axial position of the plug outlet, L [m]"""
        return self.nodes[-1].x_m

    @property
    def plug_length_m(self) -> float:
        """Length of the plug section, L − L_f [m]"""
        return self.outlet_m - self.flight_end_m

    def pitches_m(self) -> tuple[float, ...]:
        """Pitch at every node [m]"""
        if isinstance(self.pitch_m, tuple):
            return self.pitch_m
        return (float(self.pitch_m),) * len(self.nodes)

    def radii_at(self, x_m: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], ...]:
        """Case radius, shaft radius and pitch at positions x [m] (linear between nodes)."""
        xs = [n.x_m for n in self.nodes]
        x = np.asarray(x_m, dtype=float)
        return (
            np.interp(x, xs, [n.case_radius_m for n in self.nodes]),
            np.interp(x, xs, [n.shaft_radius_m for n in self.nodes]),
            np.interp(x, xs, self.pitches_m()),
        )

    @cached_property
    def breakpoints_m(self) -> tuple[float, ...]:
        """Every node plus the hopper and flight ends, sorted [m]"""
        return tuple(sorted({n.x_m for n in self.nodes} | {self.hopper_end_m, self.flight_end_m}))

    @cached_property
    def sections(self) -> tuple[Section, ...]:
        """The profile cut at every breakpoint into linear pieces, each in one section."""
        xs = self.breakpoints_m
        rc, rs, p = self.radii_at(xs)
        node_x = [n.x_m for n in self.nodes]
        pieces = []
        for i in range(len(xs) - 1):
            # breakpoints include both section ends, so a piece's start decides its section;
            # slopes come from the node pair holding it, exact however short the piece is
            kind = ("hopper" if xs[i + 1] <= self.hopper_end_m
                    else "plug" if xs[i] >= self.flight_end_m else "screw")
            j = min(bisect.bisect_right(node_x, xs[i]) - 1, len(node_x) - 2)
            a, b = self.nodes[j], self.nodes[j + 1]
            dx = b.x_m - a.x_m
            pieces.append(Section(kind, xs[i], xs[i + 1], float(rc[i]), float(rc[i + 1]),
                                  float(rs[i]), float(rs[i + 1]), float(p[i]), float(p[i + 1]),
                                  (a.case_radius_m - b.case_radius_m) / dx,
                                  (a.shaft_radius_m - b.shaft_radius_m) / dx))
        return tuple(pieces)


def helix_angle_rad(pitch_m: FloatArray, mean_radius_m: FloatArray) -> FloatArray:
    """Mean helix angle φ̄_h = atan(pitch / (2π R̄)), Eq. 76 [rad].

    >>> import math
    >>> math.degrees(float(helix_angle_rad(2 * math.pi * 0.02, 0.02)))  # pitch = circumference
    45.0
    """
    return np.arctan2(pitch_m, 2.0 * np.pi * mean_radius_m)


def channel_width_m(pitch_m: FloatArray, mean_radius_m: FloatArray,
                    flight_thickness_m: float) -> FloatArray:
    """Channel width normal to the flights, w = p cos φ̄_h − e [m].

    The thesis leaves w undefined; this is the usual single-start extruder definition
    (MODEL_NOTES.md).

    >>> import math
    >>> round(float(channel_width_m(2 * math.pi * 0.02, 0.02, 0.005)), 6)  # p cos 45° − e
    0.083858
    """
    return pitch_m * np.cos(helix_angle_rad(pitch_m, mean_radius_m)) - flight_thickness_m



def _finite(field: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ModelInputError(field, f"must be a finite number, got {value!r}")
    return float(value)


def _validate(g: Geometry) -> None:
    if len(g.nodes) < 2:
        raise ModelInputError("geometry.nodes", f"needs at least 2 nodes, got {len(g.nodes)}")
    previous_x = -math.inf
    for i, node in enumerate(g.nodes):
        path = f"geometry.nodes[{i}]"
        x = _finite(f"{path}.x_m", node.x_m)
        rc = _finite(f"{path}.case_radius_m", node.case_radius_m)
        rs = _finite(f"{path}.shaft_radius_m", node.shaft_radius_m)
        if x <= previous_x:
            raise ModelInputError(f"{path}.x_m", f"must be greater than nodes[{i - 1}].x_m "
                                  f"({previous_x}); got {x} (zero-length or reversed segment)")
        if rs < 0.0:
            raise ModelInputError(f"{path}.shaft_radius_m", f"must be >= 0, got {rs}")
        if rc <= rs:
            raise ModelInputError(f"{path}.case_radius_m", f"must exceed shaft_radius_m ({rs}) "
                                  f"so the annulus stays open, got {rc}")
        previous_x = x
    x0, x_end = g.nodes[0].x_m, g.nodes[-1].x_m
    lh = _finite("geometry.hopper_end_m", g.hopper_end_m)
    lf = _finite("geometry.flight_end_m", g.flight_end_m)
    if not x0 <= lh:
        raise ModelInputError("geometry.hopper_end_m", f"must be >= nodes[0].x_m ({x0}), got {lh}")
    if not lh < lf:
        raise ModelInputError("geometry.flight_end_m", f"must exceed hopper_end_m ({lh}), got {lf}")
    if not lf <= x_end:
        raise ModelInputError("geometry.flight_end_m",
                              f"must not exceed the last node's x_m ({x_end}), got {lf}")
    e = _finite("geometry.flight_thickness_m", g.flight_thickness_m)
    if e < 0.0:
        raise ModelInputError("geometry.flight_thickness_m", f"must be >= 0, got {e}")
    _validate_pitch(g)
    _validate_tapers(g)
    _validate_channel(g)


def _validate_pitch(g: Geometry) -> None:
    if isinstance(g.pitch_m, tuple):
        if len(g.pitch_m) != len(g.nodes):
            raise ModelInputError("geometry.pitch_m", f"needs one value per node "
                                  f"({len(g.nodes)}), got {len(g.pitch_m)}")
        for i, p in enumerate(g.pitch_m):
            if _finite(f"geometry.pitch_m[{i}]", p) <= 0.0:
                raise ModelInputError(f"geometry.pitch_m[{i}]", f"must be > 0, got {p}")
    elif _finite("geometry.pitch_m", g.pitch_m) <= 0.0:
        raise ModelInputError("geometry.pitch_m", f"must be > 0, got {g.pitch_m}")


def _validate_tapers(g: Geometry) -> None:
    limit = math.tan(math.radians(MAX_TAPER_DEG))
    for i in range(1, len(g.nodes)):
        a, b = g.nodes[i - 1], g.nodes[i]
        dx = b.x_m - a.x_m
        for field, d in (("case_radius_m", b.case_radius_m - a.case_radius_m),
                         ("shaft_radius_m", b.shaft_radius_m - a.shaft_radius_m)):
            if abs(d) > limit * dx:
                angle = math.degrees(math.atan(abs(d) / dx))
                raise ModelInputError(f"geometry.nodes[{i}].{field}", f"taper half-angle "
                                      f"{angle:.1f}° from nodes[{i - 1}] exceeds "
                                      f"{MAX_TAPER_DEG:.0f}° (a shoulder, not a taper)")


def _validate_channel(g: Geometry) -> None:
    xs = [x for x in g.breakpoints_m if g.hopper_end_m <= x <= g.flight_end_m]
    rc, rs, p = g.radii_at(xs)
    w = np.asarray(channel_width_m(p, 0.5 * (rc + rs), g.flight_thickness_m))
    # w = (p⁻² + (2πR̄)⁻²)^(-1/2) is a power mean, concave in (p, R̄): along a linear piece its
    # minimum sits at a breakpoint.
    worst = int(np.argmin(w))
    if w[worst] <= 0.0:
        raise ModelInputError("geometry.flight_thickness_m", f"leaves no channel at x = "
                              f"{xs[worst]} m (w = p cos φ̄_h − e = {w[worst]:.4g} m)")


def nodes_from(rows: Sequence[tuple[float, float, float]]) -> tuple[Node, ...]:
    """Nodes from ``(x_m, case_radius_m, shaft_radius_m)`` rows.

    >>> nodes_from([(0.0, 0.03, 0.01)])[0].case_radius_m
    0.03
    """
    return tuple(Node(*row) for row in rows)
