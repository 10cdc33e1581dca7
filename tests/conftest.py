"""Shared scene builders and Hypothesis strategies for the model tests."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from model import Feedstock, Geometry, ModelInputError, Node, Scene

settings.register_profile("ci", deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                       HealthCheck.filter_too_much])
settings.load_profile("ci")


def straight_geometry(case_m: float = 0.0381, shaft_m: float = 0.0159, plug_m: float = 0.17,
                      pitch_m: float = 0.0508) -> Geometry:
    """Constant annulus everywhere: hopper 0-0.15 m, flights to 0.33 m, then the plug."""
    return Geometry((Node(0.0, case_m, shaft_m), Node(0.33 + plug_m, case_m, shaft_m)),
                    hopper_end_m=0.15, flight_end_m=0.33, pitch_m=pitch_m,
                    flight_thickness_m=0.0064)


def converging_plug_geometry(alpha_deg: float, taper_m: float = 0.04,
                             outlet_case_m: float = 0.0245, shaft_m: float = 0.0159,
                             straight_m: float = 0.13) -> Geometry:
    """Flights to 0.33 m, then a plug converging at half-angle α over ``taper_m``, then straight."""
    entry_case_m = outlet_case_m + taper_m * math.tan(math.radians(alpha_deg))
    return Geometry((Node(0.0, entry_case_m, shaft_m), Node(0.33, entry_case_m, shaft_m),
                     Node(0.33 + taper_m, outlet_case_m, shaft_m),
                     Node(0.33 + taper_m + straight_m, outlet_case_m, shaft_m)),
                    hopper_end_m=0.15, flight_end_m=0.33, pitch_m=0.0508,
                    flight_thickness_m=0.0064)


def variable_pitch_geometry() -> Geometry:
    """Tapered shaft and case in the flights, converging then straight plug, pitch per node."""
    return Geometry((Node(0.0, 0.04, 0.015), Node(0.1, 0.04, 0.015), Node(0.3, 0.035, 0.017),
                     Node(0.36, 0.03, 0.017), Node(0.42, 0.026, 0.017), Node(0.6, 0.026, 0.017)),
                    hopper_end_m=0.1, flight_end_m=0.36,
                    pitch_m=(0.06, 0.06, 0.05, 0.04, 0.04, 0.04), flight_thickness_m=0.005)


def scene(geometry: Geometry, phi_w: float = 21.8, phi_i: float = 50.0,
          backpressure_pa: float = 273e3, **kwargs: object) -> Scene:
    return Scene(geometry, Feedstock(phi_w, phi_i), backpressure_pa, **kwargs)  # type: ignore[arg-type]


@st.composite
def geometries(draw: st.DrawFn) -> Geometry:
    """Valid geometries across the model's domain (gentle to steep tapers, variable pitch)."""
    count = draw(st.integers(2, 6))
    x = [0.0]
    for _ in range(count - 1):
        x.append(x[-1] + draw(st.floats(0.02, 0.3)))
    case = [draw(st.floats(0.015, 0.08)) for _ in range(count)]
    for i in range(1, count):  # keep every taper below 45°
        dx = x[i] - x[i - 1]
        case[i] = min(max(case[i], case[i - 1] - 0.9 * dx), case[i - 1] + 0.9 * dx)
    shaft_fraction = draw(st.floats(0.0, 0.7))
    nodes = tuple(Node(xi, ci, min(case) * shaft_fraction) for xi, ci in zip(x, case, strict=True))
    hopper = draw(st.floats(0.0, 0.4)) * x[-1]
    flight = hopper + draw(st.floats(0.2, 1.0)) * (x[-1] - hopper)
    pitch: float | tuple[float, ...] = draw(
        st.floats(0.03, 0.1) | st.tuples(*[st.floats(0.03, 0.1)] * count))
    try:
        return Geometry(nodes, hopper, flight, pitch, draw(st.floats(0.0, 0.008)))
    except ModelInputError:
        from hypothesis import reject

        reject()


feedstocks = st.builds(
    Feedstock,
    wall_friction_angle_deg=st.floats(5.0, 40.0),
    internal_friction_angle_deg=st.floats(25.0, 70.0),
    walker_case=st.floats(0.6, 1.4),
    walker_shaft=st.floats(0.6, 1.4),
)
backpressures = st.floats(1e3, 2e6)
