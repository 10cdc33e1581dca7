"""Property tests over the whole valid domain (Hypothesis): finiteness, linearity, splitting,
closed form against the ODE integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from conftest import backpressures, feedstocks, geometries
from model import (
    Feedstock,
    Geometry,
    ModelRangeError,
    ModelResult,
    Node,
    OdeOptions,
    Scene,
    evaluate,
)


def scalars(r: ModelResult) -> list[float]:
    t = r.torque
    return [r.peak_pressure_pa, r.flight_end_pressure_pa, t.plug_shaft_nm, t.screw_shaft_nm,
            t.screw_leading_flight_nm, t.screw_trailing_flight_nm]


def evaluate_or_overflow(scene: Scene) -> ModelResult | None:
    try:
        return evaluate(scene)
    except ModelRangeError:
        return None


@settings(max_examples=300)
@given(geometries(), feedstocks, backpressures, st.booleans())
def test_every_output_is_finite(geometry: Geometry, feedstock: Feedstock, sigma: float,
                                trailing: bool) -> None:
    """Across the valid domain: a result is all finite and non-negative, or a clean
    ModelRangeError (overflow); never NaN or inf."""
    result = evaluate_or_overflow(Scene(geometry, feedstock, sigma, trailing, 4.0))
    if result is None:
        return
    values = [*scalars(result), result.peak_x_m, result.power_w or 0.0]
    assert all(math.isfinite(v) for v in values)
    assert all(v >= 0.0 for v in scalars(result))
    assert np.all(np.isfinite(result.profile.pressure_pa))
    assert np.all(np.isfinite(result.profile.torque_per_length_nm_per_m))
    assert result.peak_pressure_pa >= result.flight_end_pressure_pa * (1 - 1e-14)
    assert result.peak_pressure_pa >= result.backpressure_pa * (1 - 1e-14)
    assert set(result.profile.x_m).issuperset(n.x_m for n in geometry.nodes)


@settings(max_examples=200)
@given(geometries(), feedstocks, backpressures, st.floats(1e-3, 1e3))
def test_results_are_linear_in_backpressure(geometry: Geometry, feedstock: Feedstock,
                                            sigma: float, factor: float) -> None:
    """MODEL_NOTES: everything is linear in σ_out; here to 1e-14 relative (rounding only)."""
    base = evaluate_or_overflow(Scene(geometry, feedstock, sigma))
    scaled = evaluate_or_overflow(Scene(geometry, feedstock, sigma * factor))
    if base is None or scaled is None:
        return
    for a, b in zip(scalars(scaled), scalars(base), strict=True):
        assert a == pytest.approx(b * factor, rel=1e-14, abs=1e-300)
    assert scaled.peak_x_m == base.peak_x_m


def split(geometry: Geometry, piece: int, fraction: float) -> Geometry:
    """The same geometry with one node inserted inside node piece ``piece``."""
    a, b = geometry.nodes[piece], geometry.nodes[piece + 1]
    x = a.x_m + fraction * (b.x_m - a.x_m)
    node = Node(x, a.case_radius_m + fraction * (b.case_radius_m - a.case_radius_m),
                a.shaft_radius_m + fraction * (b.shaft_radius_m - a.shaft_radius_m))
    nodes = (*geometry.nodes[: piece + 1], node, *geometry.nodes[piece + 1:])
    pitch = geometry.pitch_m
    if isinstance(pitch, tuple):
        p = pitch[piece] + fraction * (pitch[piece + 1] - pitch[piece])
        pitch = (*pitch[: piece + 1], p, *pitch[piece + 1:])
    return Geometry(nodes, geometry.hopper_end_m, geometry.flight_end_m, pitch,
                    geometry.flight_thickness_m)


@settings(max_examples=200)
@given(geometries(), feedstocks, st.data())
def test_splitting_a_segment_changes_nothing(geometry: Geometry, feedstock: Feedstock,
                                             data: st.DataObject) -> None:
    """A node inserted on a straight line between two nodes changes no result; 1e-10 relative
    (the inserted radii are rounded, so slopes differ in the last bits)."""
    piece = data.draw(st.integers(0, len(geometry.nodes) - 2))
    fraction = data.draw(st.floats(0.05, 0.95))
    base = evaluate_or_overflow(Scene(geometry, feedstock, 1e5))
    if base is None or base.per_unit.peak_pressure_ratio > 1e12:
        return
    finer = evaluate(Scene(split(geometry, piece, fraction), feedstock, 1e5))
    for a, b in zip(scalars(finer), scalars(base), strict=True):
        assert a == pytest.approx(b, rel=1e-10, abs=1e-12)


# Found by Hypothesis: no shaft, a 10° diverging plug taper, variable pitch. DOP853 at rtol 1e-12
# ends 1.3e-10 off here (the closed form equals the mpmath reference to 1e-16), beyond the 100 ×
# rtol the model allows, so the ODE result rightly carries ODE_TOLERANCE_NOT_MET; the two still
# agree to the 1e-9.
_DIVERGING_PLUG = Geometry(
    (Node(0.0, 0.0625, 0.0), Node(0.03125, 0.04296875, 0.0), Node(0.203125, 0.01953125, 0.0),
     Node(0.453125, 0.0625, 0.0), Node(0.578125, 0.0625, 0.0)), 0.072265625, 0.3251953125,
    (0.0625, 0.08984375, 0.037109375, 0.0625, 0.0625), 0.0)


@settings(max_examples=40)
@given(geometries(), feedstocks, backpressures)
@example(_DIVERGING_PLUG, Feedstock(5.0, 25.0), 1000.0)
def test_closed_form_equals_the_ode_integrator(geometry: Geometry, feedstock: Feedstock,
                                               sigma: float) -> None:
    """Closed form vs scipy DOP853 at rtol 1e-12: equal to 1e-9 relative (issue's bound).

    Whether the integrator met its own tolerance is scipy's matter; the model reports a miss
    (``ODE_TOLERANCE_NOT_MET``, tested in test_failure_regimes.py), so it is not asserted here.
    """
    scene = Scene(geometry, feedstock, sigma)
    closed = evaluate_or_overflow(scene)
    if closed is None or closed.per_unit.peak_pressure_ratio > 1e100:
        return
    ode = evaluate(scene, method="ode", ode=OdeOptions("DOP853", rtol=1e-12, atol=1e-16))
    for a, b in zip(scalars(ode), scalars(closed), strict=True):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9 * max(scalars(closed)))
    np.testing.assert_allclose(ode.profile.pressure_pa, closed.profile.pressure_pa, rtol=1e-9)
