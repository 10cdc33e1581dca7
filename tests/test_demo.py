"""The demo feeder's variants: a straight plug, and a plug that converges after the flights
like the thesis' screw (Table 7.3, Fig. 7.8)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from model import (
    DEMO_VARIANTS,
    ModelInputError,
    Scene,
    WarningCode,
    demo_geometry,
    demo_scene,
    evaluate,
    scene_from_dict,
)
from model.feedstock import psi_w, taper_coefficients

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "converging_plug.json"


def test_the_variants_share_bore_outlet_annulus_and_sections() -> None:
    straight, converging = (demo_geometry(variant=v) for v in DEMO_VARIANTS)
    assert DEMO_VARIANTS == ("straight", "converging")
    assert straight.nodes[0] == converging.nodes[0]  # same bore and shaft at the inlet
    assert straight.nodes[-1] == converging.nodes[-1]  # same outlet annulus
    for g in (straight, converging):
        assert (g.hopper_end_m, g.flight_end_m, g.outlet_m) == (0.15, 0.33, 0.5)


def test_the_converging_plug_tapers_just_after_the_flights_then_runs_straight() -> None:
    plug = [s for s in demo_geometry(variant="converging").sections if s.kind == "plug"]
    taper, straight = plug
    assert taper.x0_m == 0.33 and taper.case0_m > taper.case1_m  # converging towards the outlet
    assert straight.case_slope == 0.0 and straight.shaft_slope == 0.0
    assert all(s.case_slope == 0.0 for s in demo_geometry().sections if s.kind == "plug")


def eq59_numerator(phi_w: float, phi_i: float, alpha: float, rc: float, rs: float) -> float:
    """Eq. 59's numerator with D_c = D_s = 1, written out in the test; its sign is g's."""
    a, b = taper_coefficients(phi_w, phi_i, alpha)
    t = math.tan(alpha)
    return float(a * rc * t + b * rc + psi_w(phi_w, phi_i) * rs - rc * t)


def test_the_taper_angle_sits_between_the_thesis_failure_and_the_low_friction_corner() -> None:
    """The docstring's justification, derived here from Eq. 59: at the taper's 7.8° the area term
    wins over the whole taper for Table 7.3's inputs (φ_w 0.381, φ_i 0.873 rad) and the demo
    feedstock, and loses for the sweep's φ_i 37.5°."""
    taper = next(s for s in demo_geometry(variant="converging").sections if s.kind == "plug")
    alpha = math.atan(taper.case_slope)
    assert math.degrees(alpha) == pytest.approx(7.8, abs=0.05)
    ends = [(taper.case0_m, taper.shaft0_m), (taper.case1_m, taper.shaft1_m)]
    for phi_w, phi_i in ((0.381, 0.873), (math.radians(21.8014), math.radians(50.0))):
        assert all(eq59_numerator(phi_w, phi_i, alpha, rc, rs) < 0 for rc, rs in ends)
    low = (math.radians(21.8014), math.radians(37.5))
    assert all(eq59_numerator(*low, alpha, rc, rs) > 0 for rc, rs in ends)


def test_the_converging_demo_shows_the_thesis_failure_and_the_straight_one_does_not() -> None:
    """§7.1: in the converging section the predicted pressure falls upstream."""
    converging = evaluate(demo_scene("converging"))
    assert WarningCode.PRESSURE_FALLS_UPSTREAM in converging.warning_codes
    assert converging.peak_x_m == 0.37  # the taper's downstream end, not the flight end
    assert not evaluate(demo_scene()).warnings
    assert demo_scene("straight") == demo_scene()


def test_the_converging_demo_has_the_example_plug() -> None:
    """examples/converging_plug.json describes the same feeder geometry (one node fewer, on a
    straight stretch of the bore), so with the example's feedstock the results agree to
    rounding (1e-12)."""
    example = scene_from_dict(json.loads(EXAMPLE.read_text(encoding="utf-8")))
    demo = Scene(demo_geometry(variant="converging"), example.feedstock, example.backpressure_pa)
    a, b = evaluate(example), evaluate(demo)
    assert b.peak_pressure_pa == pytest.approx(a.peak_pressure_pa, rel=1e-12)
    assert b.torque.total_nm == pytest.approx(a.torque.total_nm, rel=1e-12)


def test_an_unknown_variant_names_the_known_ones() -> None:
    with pytest.raises(ModelInputError, match=r"^variant: must be one of straight, converging, "
                                              r"got 'tapered'$"):
        demo_scene("tapered")
    with pytest.raises(ModelInputError, match=r"^variant:"):
        demo_geometry(variant="")
