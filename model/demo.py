"""The shipped demo feeder: a *representative* pilot-scale compression screw feeder.

The thesis' dimensioned figures are not in its text, so these numbers are not the thesis'
geometry: a 76.2 mm (3") bore with a 31.8 mm (1.25") shaft through the hopper and feed zone, a
compression throat over the last 80 mm of flights, and a 170 mm plug whose outlet annulus
(R_c 24.5 mm, R_s 15.9 mm: ≈ 1090 mm²) matches the ≈ 1000 mm² the thesis' force-to-pressure
pairing implies (MODEL_NOTES.md). Screw: 2" pitch (the thesis' base pitch), 6.4 mm flights.
Feedstock: the DEM corn stover (μ_pb = 0.4 → φ_w = 21.8° by Eq. 81; μ_pp = 0.5 → φ_i = 50°, the
Ketterhagen point inferred from Table 7.3 and §7.1, see
:data:`model.feedstock.KETTERHAGEN_PHI_I_DEG`) at the 273 kPa mean backpressure of Table 7.3
and the DEM's 5 rad/s.

Two variants (:data:`DEMO_VARIANTS`), the same bore and the same outlet annulus:

* ``straight`` (default): the throat converges to the outlet radius at the end of the flights
  and the plug is straight. Its pressure rises all the way upstream (Eq. 42).
* ``converging``: like the thesis' screw (Table 7.3, Fig. 7.8: "there is a convergence in the
  outer case after the screw flights end", §4.3.1), the plug first tapers, then runs straight;
  see :func:`demo_geometry` for the taper. With the demo feedstock it shows the thesis' known
  converging-section failure (§7.1): ``PRESSURE_FALLS_UPSTREAM``.
"""

from __future__ import annotations

from model.chain import Scene
from model.errors import ModelInputError
from model.feedstock import Feedstock
from model.geometry import Geometry, Node, nodes_from

INCH_M = 0.0254
"""One inch [m]"""
DEMO_VARIANTS = ("straight", "converging")
"""Names of the demo feeder's variants"""

_BORE = (0.0381, 0.0159)
_OUTLET = (0.0245, 0.0159)
_PROFILES: dict[str, tuple[Node, ...]] = {
    "straight": nodes_from([
        (0.000, *_BORE), (0.150, *_BORE), (0.250, *_BORE),
        (0.330, *_OUTLET), (0.500, *_OUTLET),
    ]),
    "converging": nodes_from([
        (0.000, *_BORE), (0.150, *_BORE), (0.250, *_BORE),
        (0.330, 0.0300, 0.0159), (0.370, *_OUTLET), (0.500, *_OUTLET),
    ]),
}


def demo_geometry(pitch_m: float | tuple[float, ...] = 2.0 * INCH_M,
                  variant: str = "straight") -> Geometry:
    """The demo feeder's geometry, optionally with another pitch [m] (one value, or one per node
    of the variant's profile) and in another variant (:data:`DEMO_VARIANTS`).

    Both variants: hopper 0–150 mm, flights to 330 mm (the throat from 250 mm), plug to the
    outlet at 500 mm. ``converging``: the throat narrows the case 38.1 → 30.0 mm, the plug tapers
    30.0 → 24.5 mm over its first 40 mm, then runs straight for 130 mm. The taper's half-angle,
    atan(5.5/40) = 7.8°, is representative, chosen so that

    * it exceeds the half-angle (≈ 5.9°) beyond which, with the thesis' screw inputs (Table 7.3:
      φ_w 0.381 rad, φ_i 0.873 rad) and the demo feedstock, the area term of Eq. 59 outweighs
      friction — the thesis reports exactly that for its screw's converging section (§7.1,
      Figs. 7.6 and 7.8) — while staying below the ≈ 12° at which it would for the sweep's
      φ_i 37.5°, so the sweep over this variant shows both regimes;
    * it is far below the 30° where the slice balance gets rough (``STEEP_TAPER``), and of the
      order of the throat's own convergence (38.1 → 30 mm over 80 mm: 5.8°).

    The same plug is ``examples/converging_plug.json``'s. Raises
    :class:`~model.errors.ModelInputError` naming ``variant`` for an unknown variant.

    >>> demo_geometry().plug_length_m
    0.17
    >>> [round(n.case_radius_m * 1e3, 1) for n in demo_geometry(variant="converging").nodes[3:]]
    [30.0, 24.5, 24.5]
    """
    if variant not in _PROFILES:
        raise ModelInputError("variant", f"must be one of {', '.join(DEMO_VARIANTS)}, "
                              f"got {variant!r}")
    return Geometry(nodes=_PROFILES[variant], hopper_end_m=0.150, flight_end_m=0.330,
                    pitch_m=pitch_m, flight_thickness_m=0.0064)


def demo_feedstock() -> Feedstock:
    """Milled corn stover as the thesis' DEM models it (Table 4.2, Eq. 81, Fig. 6.5)."""
    return Feedstock(wall_friction_angle_deg=21.80140948635181, internal_friction_angle_deg=50.0,
                     name="corn stover (DEM, μ_pb 0.4, μ_pp 0.5)")


def demo_scene(variant: str = "straight") -> Scene:
    """The demo feeder (``variant`` of :data:`DEMO_VARIANTS`) at the thesis' mean backpressure
    and DEM screw speed.

    >>> from model import evaluate
    >>> evaluate(demo_scene("converging")).warning_codes[0]
    'PRESSURE_FALLS_UPSTREAM'
    """
    return Scene(demo_geometry(variant=variant), demo_feedstock(), backpressure_pa=273_000.0,
                 trailing_flight=True, screw_speed_rad_s=5.0)
