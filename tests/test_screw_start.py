"""The screw section's starting pressure (Eq. 63's P_max): flight end (MODEL_NOTES) or peak
(thesis §5.1), and the warning that says which was used when they differ."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import converging_plug_geometry, straight_geometry
from model import (
    Feedstock,
    ModelInputError,
    Scene,
    WarningCode,
    evaluate,
    evaluate_batch,
    scene_from_dict,
)
from model.reference import reference_evaluate

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "converging_plug.json"


def both_starts(scene: Scene) -> tuple[Scene, Scene]:
    return (Scene(scene.geometry, scene.feedstock, scene.backpressure_pa, scene.trailing_flight,
                  scene.screw_speed_rad_s, "flight_end"),
            Scene(scene.geometry, scene.feedstock, scene.backpressure_pa, scene.trailing_flight,
                  scene.screw_speed_rad_s, "peak"))


def test_the_default_is_the_flight_end() -> None:
    """MODEL_NOTES fixes P_max = σ at the plug inlet; the default follows it."""
    scene = Scene(straight_geometry(), Feedstock(21.8, 50.0), 2e5)
    assert scene.screw_start == "flight_end"
    result = evaluate(scene)
    assert result.screw_start == "flight_end"
    assert result.screw_start_pressure_pa == result.flight_end_pressure_pa
    assert result.as_dict()["screw_start"] == "flight_end"


def test_in_a_straight_plug_both_starts_are_identical() -> None:
    """Limit case: in a straight plug g > 0 throughout (Eq. 42), so the pressure peaks at the
    plug inlet and P_max is the same either way: results equal exactly, no warning."""
    flight_end, peak = (evaluate(s) for s in
                        both_starts(Scene(straight_geometry(), Feedstock(21.8, 50.0), 273e3)))
    assert peak.peak_x_m == flight_end.peak_x_m == 0.33
    assert peak.torque == flight_end.torque
    assert peak.screw_start_pressure_pa == flight_end.screw_start_pressure_pa
    assert WarningCode.PEAK_NOT_AT_FLIGHT_END not in peak.warning_codes + flight_end.warning_codes


@pytest.mark.parametrize("alpha_deg", [8.0, 15.0])
def test_a_peak_start_scales_the_screw_torque_by_peak_over_flight_end(alpha_deg: float) -> None:
    """Limit case derived from Eq. 63 (P ∝ P_max) and Eq. 73 (dT/dx ∝ P): in a converging plug
    whose pressure falls upstream of its peak, the peak-start screw torque is the flight-end one
    × peak / flight-end pressure, face by face; the plug torque (Eq. 66) does not move.
    Tolerance 1e-14 (rounding of the same products)."""
    scene = Scene(converging_plug_geometry(alpha_deg), Feedstock(16.7, 65.0), 36e3)
    flight_end, peak = (evaluate(s) for s in both_starts(scene))
    ratio = flight_end.peak_pressure_pa / flight_end.flight_end_pressure_pa
    assert ratio > 1.01  # the case the option exists for
    for face in ("screw_shaft_nm", "screw_leading_flight_nm", "screw_trailing_flight_nm"):
        assert getattr(peak.torque, face) == pytest.approx(
            getattr(flight_end.torque, face) * ratio, rel=1e-14)
    assert peak.torque.plug_nm == flight_end.torque.plug_nm
    assert peak.peak_pressure_pa == flight_end.peak_pressure_pa
    assert peak.screw_start_pressure_pa == peak.peak_pressure_pa
    assert flight_end.screw_start_pressure_pa == flight_end.flight_end_pressure_pa


def test_the_warning_says_which_start_was_used_and_what_the_other_would_change() -> None:
    """examples/converging_plug.json: the issue's figure, +15.6 % screw torque from the peak."""
    data = json.loads(EXAMPLE.read_text(encoding="utf-8"))
    flight_end = evaluate(scene_from_dict(data))
    peak = evaluate(scene_from_dict({**data, "screw_start": "peak"}))
    ratio = flight_end.peak_pressure_pa / flight_end.flight_end_pressure_pa
    assert ratio == pytest.approx(1.1555, abs=1e-4)
    (w_fe,) = [w for w in flight_end.warnings if w.code == WarningCode.PEAK_NOT_AT_FLIGHT_END]
    (w_peak,) = [w for w in peak.warnings if w.code == WarningCode.PEAK_NOT_AT_FLIGHT_END]
    assert "screw_start 'flight_end'" in w_fe.message and "+15.6 %" in w_fe.message
    assert "screw_start 'peak'" in w_peak.message
    assert f"{100 * (1 / ratio - 1):+.3g} %" in w_peak.message
    assert peak.torque.screw_nm / flight_end.torque.screw_nm == pytest.approx(ratio, rel=1e-14)


def test_the_profile_rises_to_the_chosen_start_at_the_flight_end() -> None:
    """Eq. 63 at x = L_f gives P_max: the profile's last flighted point holds the start used."""
    scene = Scene(converging_plug_geometry(15.0), Feedstock(16.7, 65.0), 36e3)
    for s in both_starts(scene):
        result = evaluate(s)
        p = result.profile
        at_flight_end = int(np.flatnonzero(p.x_m == 0.33)[0])
        assert p.section[at_flight_end] == "screw"
        assert p.pressure_pa[at_flight_end] == pytest.approx(result.screw_start_pressure_pa,
                                                             rel=1e-14)


def test_batch_and_ode_take_the_option_too() -> None:
    """The batch keyword and the ODE cross-check use the same start as the scene."""
    geometry = converging_plug_geometry(15.0)
    scenes = [Scene(geometry, Feedstock(16.7, phi), 36e3, screw_start="peak")
              for phi in (50.0, 65.0)]
    batch = evaluate_batch(geometry, 36e3, 16.7, [50.0, 65.0], screw_start="peak")
    assert batch.screw_start == "peak"
    for i, scene in enumerate(scenes):
        single = evaluate(scene)
        assert batch.screw_torque_nm[i] == pytest.approx(single.torque.screw_nm, rel=1e-13)
        ode = evaluate(scene, method="ode")
        assert ode.torque.screw_nm == pytest.approx(single.torque.screw_nm, rel=1e-9)


def test_the_peak_start_matches_the_mpmath_reference() -> None:
    """Independent evaluation (model/reference.py) with P_max = the peak; 1e-12 relative."""
    scene = Scene(converging_plug_geometry(6.0, taper_m=0.1, outlet_case_m=0.0215,
                                           shaft_m=0.020), Feedstock(21.8, 50.0), 1e5,
                  screw_start="peak")
    result, ref = evaluate(scene), reference_evaluate(scene, digits=20)
    assert result.peak_pressure_pa > result.flight_end_pressure_pa  # an interior peak
    assert result.torque.screw_nm == pytest.approx(ref.screw_torque_nm, rel=1e-12)
    assert result.torque.plug_nm == pytest.approx(ref.plug_torque_nm, rel=1e-12)
    assert math.isclose(result.screw_start_pressure_pa, ref.peak_pressure_pa, rel_tol=1e-12)


@pytest.mark.parametrize("build", [
    lambda: Scene(straight_geometry(), Feedstock(20, 50), 1e5, screw_start="inlet"),  # type: ignore[arg-type]
    lambda: evaluate_batch(straight_geometry(), 1e5, 20.0, 50.0, screw_start="max"),  # type: ignore[arg-type]
])
def test_an_unknown_start_is_an_input_error(build: object) -> None:
    with pytest.raises(ModelInputError, match="screw_start: must be one of flight_end, peak"):
        build()  # type: ignore[operator]


def test_the_scene_json_takes_the_option_strictly() -> None:
    data = json.loads(EXAMPLE.read_text(encoding="utf-8"))
    assert scene_from_dict({**data, "screw_start": "peak"}).screw_start == "peak"
    with pytest.raises(ModelInputError, match=r"^screw_start: input should be 'flight_end' or "):
        scene_from_dict({**data, "screw_start": "maximum"})
