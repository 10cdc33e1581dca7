"""Every regime where a formula or a method breaks fails cleanly or warns (issue 2, §3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import converging_plug_geometry, scene, straight_geometry
from model import (
    Feedstock,
    Geometry,
    ModelInputError,
    ModelIntegrationError,
    ModelRangeError,
    Node,
    OdeOptions,
    Scene,
    WarningCode,
    evaluate,
)


def test_wall_rougher_than_material_is_capped_and_warned() -> None:
    """sin φ_w > sin φ_i leaves ω (Eq. 28) undefined: φ_w,eff = φ_i, warned, finite."""
    rough = evaluate(scene(straight_geometry(), phi_w=60.0, phi_i=45.0))
    capped = evaluate(scene(straight_geometry(), phi_w=45.0, phi_i=45.0))
    assert WarningCode.WALL_FRICTION_CAPPED in rough.warning_codes
    assert WarningCode.WALL_FRICTION_CAPPED not in capped.warning_codes
    assert rough.effective_wall_friction_angle_deg == pytest.approx(45.0)
    assert rough.peak_pressure_pa == capped.peak_pressure_pa
    assert rough.torque.total_nm == capped.torque.total_nm


def test_converging_segment_where_area_wins_is_warned_and_kept() -> None:
    """§7.1: g < 0 in a taper; the warning names the span, the value is kept (not clipped)."""
    result = evaluate(scene(converging_plug_geometry(alpha_deg=15.0), phi_w=16.7, phi_i=65.0))
    (warning,) = [w for w in result.warnings if w.code == WarningCode.PRESSURE_FALLS_UPSTREAM]
    assert "0.33-0.37" in warning.message
    assert result.plug_pieces[1].pressure_ratio < 1.0


def test_nearly_closed_annulus_warns_and_closed_annulus_is_an_error() -> None:
    """R_c → R_s: g ∝ 1/(R_c − R_s); a gap under 5 % warns, no gap is an input error."""
    narrow = evaluate(scene(straight_geometry(0.0200, 0.0195, plug_m=0.01)))
    assert WarningCode.NARROW_ANNULUS in narrow.warning_codes
    assert math.isfinite(narrow.peak_pressure_pa)
    with pytest.raises(ModelInputError, match=r"geometry\.nodes\[0\]\.case_radius_m"):
        straight_geometry(0.0159, 0.0159)


def test_steep_taper_warns_and_a_shoulder_is_an_error() -> None:
    """Half-angles over 30° warn (slice model rough); over 60° are rejected with the node."""
    steep = evaluate(scene(converging_plug_geometry(alpha_deg=40.0, taper_m=0.01)))
    assert WarningCode.STEEP_TAPER in steep.warning_codes
    with pytest.raises(ModelInputError, match=r"nodes\[2\]\.case_radius_m: taper half-angle"):
        converging_plug_geometry(alpha_deg=70.0, taper_m=0.01)


def test_zero_length_segment_is_an_error() -> None:
    """Two nodes at one x (a radial step) have no model: the error names the node."""
    with pytest.raises(ModelInputError, match=r"geometry\.nodes\[1\]\.x_m: must be greater"):
        Geometry((Node(0.0, 0.03, 0.01), Node(0.0, 0.03, 0.01), Node(0.5, 0.03, 0.01)),
                 0.1, 0.3, 0.05, 0.005)


def test_huge_exponent_is_a_range_error_not_inf() -> None:
    """A long plug at high friction: ln(peak/σ_out) > 700 overflows a float → ModelRangeError."""
    long_plug = straight_geometry(0.0200, 0.0159, plug_m=20.0)
    with pytest.raises(ModelRangeError, match="peak_pressure_pa: ln"):
        evaluate(scene(long_plug, phi_w=35.0, phi_i=40.0))


def test_extreme_but_representable_growth_is_warned() -> None:
    """Peak/backpressure above 1e3 is finite but beyond any plug: warned as EXTREME_GROWTH."""
    result = evaluate(scene(straight_geometry(0.0200, 0.0159, plug_m=0.6), phi_i=40.0))
    assert result.per_unit.peak_pressure_ratio > 1e3
    assert WarningCode.EXTREME_GROWTH in result.warning_codes
    assert np.all(np.isfinite(result.profile.pressure_pa))


def test_ode_integrator_over_budget_is_an_integration_error() -> None:
    """The ODE cross-check stops cleanly when it runs out of evaluations."""
    with pytest.raises(ModelIntegrationError, match="exceeded 50 right-hand-side evaluations"):
        evaluate(scene(converging_plug_geometry(10.0)), method="ode",
                 ode=OdeOptions("RK45", rtol=1e-12, max_evaluations=50))


def test_ode_integrator_missing_its_tolerance_is_reported() -> None:
    """An absolute tolerance that swamps rtol lets the solver drift: detected by the
    comparison with the closed form and reported as ODE_TOLERANCE_NOT_MET."""
    result = evaluate(scene(straight_geometry(0.0200, 0.0159, plug_m=0.6)), method="ode",
                      ode=OdeOptions("RK23", rtol=1e-8, atol=10.0))
    assert WarningCode.ODE_TOLERANCE_NOT_MET in result.warning_codes
    good = evaluate(scene(straight_geometry()), method="ode")
    assert WarningCode.ODE_TOLERANCE_NOT_MET not in good.warning_codes


def test_unknown_solver_is_an_input_error() -> None:
    with pytest.raises(ModelInputError, match="method: must be one of"):
        evaluate(scene(straight_geometry()), method="euler")


@pytest.mark.parametrize(("build", "field"), [
    (lambda: Geometry((Node(0.0, 0.03, 0.01),), 0.0, 0.1, 0.05, 0.005), "geometry.nodes"),
    (lambda: Geometry((Node(0.0, 0.03, 0.01), Node(0.5, 0.03, 0.01)), 0.3, 0.2, 0.05, 0.005),
     "geometry.flight_end_m"),
    (lambda: Geometry((Node(0.0, 0.03, 0.01), Node(0.5, 0.03, 0.01)), 0.1, 0.6, 0.05, 0.005),
     "geometry.flight_end_m"),
    (lambda: Geometry((Node(0.0, 0.03, 0.01), Node(0.5, 0.03, 0.01)), 0.1, 0.3, -0.05, 0.005),
     "geometry.pitch_m"),
    (lambda: Geometry((Node(0.0, 0.03, 0.01), Node(0.5, 0.03, 0.01)), 0.1, 0.3, (0.05,), 0.005),
     "geometry.pitch_m"),
    (lambda: Geometry((Node(0.0, 0.03, 0.01), Node(0.5, 0.03, 0.01)), 0.1, 0.3, 0.05, 0.06),
     "geometry.flight_thickness_m"),
    (lambda: Geometry((Node(0.0, 0.03, -0.01), Node(0.5, 0.03, 0.01)), 0.1, 0.3, 0.05, 0.005),
     "geometry.nodes[0].shaft_radius_m"),
    (lambda: Geometry((Node(0.0, float("nan"), 0.01), Node(0.5, 0.03, 0.01)), 0.1, 0.3, 0.05,
                      0.005), "geometry.nodes[0].case_radius_m"),
    (lambda: Scene(straight_geometry(), Feedstock(20, 50), -1.0), "backpressure_pa"),
    (lambda: Scene(straight_geometry(), Feedstock(20, 50), 1e5, True, float("inf")),
     "screw_speed_rad_s"),
])
def test_invalid_inputs_name_their_field(build: object, field: str) -> None:
    with pytest.raises(ModelInputError) as caught:
        build()  # type: ignore[operator]
    assert caught.value.field == field


def test_no_plug_is_warned() -> None:
    """Flights to the outlet: no plug seals the reactor; peak = backpressure, warned."""
    g = Geometry((Node(0.0, 0.03, 0.01), Node(0.5, 0.03, 0.01)), 0.1, 0.5, 0.05, 0.005)
    result = evaluate(Scene(g, Feedstock(20, 50), 1e5))
    assert WarningCode.NO_PLUG in result.warning_codes
    assert result.peak_pressure_pa == 1e5 and result.torque.plug_nm == 0.0


def test_tapered_shaft_in_the_plug_is_warned() -> None:
    g = Geometry((Node(0.0, 0.03, 0.01), Node(0.3, 0.03, 0.01), Node(0.5, 0.03, 0.012)),
                 0.1, 0.3, 0.05, 0.005)
    result = evaluate(Scene(g, Feedstock(20, 50), 1e5))
    assert WarningCode.SHAFT_TAPER_IN_PLUG in result.warning_codes
