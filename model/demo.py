"""The shipped demo feeder: a *representative* pilot-scale compression screw feeder.

The thesis' dimensioned figures are not in its text, so these numbers are not the thesis'
geometry: a 76.2 mm (3") bore with a 31.8 mm (1.25") shaft through the hopper and feed zone,
a compression throat converging over the last 80 mm of flights, and a straight 170 mm plug whose
outlet annulus (≈ 1080 mm²) matches the ≈ 1000 mm² the thesis' force-to-pressure pairing implies
(MODEL_NOTES.md). Screw: 2" pitch (the thesis' base pitch), 6.4 mm flights. Feedstock: the DEM
corn stover (μ_pb = 0.4 → φ_w = 21.8° by Eq. 81; μ_pp = 0.5 → φ_i = 50°, the Ketterhagen point
inferred from Table 7.3 and §7.1, see :data:`model.feedstock.KETTERHAGEN_PHI_I_DEG`) at the
273 kPa mean backpressure of Table 7.3 and the DEM's 5 rad/s.
"""

from __future__ import annotations

from model.chain import Scene
from model.feedstock import Feedstock
from model.geometry import Geometry, nodes_from

INCH_M = 0.0254
"""One inch [m]"""


def demo_geometry(pitch_m: float = 2.0 * INCH_M) -> Geometry:
    """The demo feeder's geometry, optionally with another pitch [m].

    >>> demo_geometry().plug_length_m
    0.17
    """
    return Geometry(
        nodes=nodes_from([
            (0.000, 0.0381, 0.0159),
            (0.150, 0.0381, 0.0159),
            (0.250, 0.0381, 0.0159),
            (0.330, 0.0245, 0.0159),
            (0.500, 0.0245, 0.0159),
        ]),
        hopper_end_m=0.150,
        flight_end_m=0.330,
        pitch_m=pitch_m,
        flight_thickness_m=0.0064,
    )


def demo_feedstock() -> Feedstock:
    """Milled corn stover as the thesis' DEM models it (Table 4.2, Eq. 81, Fig. 6.5)."""
    return Feedstock(wall_friction_angle_deg=21.80140948635181, internal_friction_angle_deg=50.0,
                     name="corn stover (DEM, μ_pb 0.4, μ_pp 0.5)")


def demo_scene() -> Scene:
    """The demo feeder at the thesis' mean backpressure and DEM screw speed."""
    return Scene(demo_geometry(), demo_feedstock(), backpressure_pa=273_000.0,
                 trailing_flight=True, screw_speed_rad_s=5.0)
