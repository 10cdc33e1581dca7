"""The closed form against the independent mpmath evaluation (model/reference.py) on geometries
the model code was not tuned on: the issue asks for 1e-6; the closed form reaches ~1e-13."""

from __future__ import annotations

import pytest
from hypothesis import given, settings

from conftest import converging_plug_geometry, feedstocks, geometries, variable_pitch_geometry
from model import Feedstock, Geometry, ModelRangeError, Scene, demo_scene, evaluate
from model.reference import reference_evaluate


def assert_matches_reference(scene: Scene, rel: float) -> None:
    result = evaluate(scene)
    ref = reference_evaluate(scene, digits=20)
    assert result.peak_pressure_pa == pytest.approx(ref.peak_pressure_pa, rel=rel)
    assert result.flight_end_pressure_pa == pytest.approx(ref.flight_end_pressure_pa, rel=rel)
    assert result.torque.plug_nm == pytest.approx(ref.plug_torque_nm, rel=rel, abs=1e-300)
    assert result.torque.screw_nm == pytest.approx(ref.screw_torque_nm, rel=rel)


@pytest.mark.parametrize("scene", [
    demo_scene(),
    Scene(converging_plug_geometry(8.0), Feedstock(16.7, 65.0), 36e3),
    Scene(variable_pitch_geometry(), Feedstock(25.0, 45.0, 0.9, 1.1), 5e5, False),
    Scene(converging_plug_geometry(6.0, taper_m=0.1, outlet_case_m=0.0215, shaft_m=0.020),
          Feedstock(21.8, 50.0), 1e5),
], ids=["demo", "table-7.2-like taper", "variable pitch", "interior peak"])
def test_closed_form_matches_the_reference(scene: Scene) -> None:
    """Tolerance 1e-12 relative: both are exact evaluations of the same equations."""
    assert_matches_reference(scene, rel=1e-12)


@settings(max_examples=12)
@given(geometries(), feedstocks)
def test_closed_form_matches_the_reference_on_random_geometries(geometry: Geometry,
                                                                feedstock: Feedstock) -> None:
    """Random valid geometries and feedstocks; tolerance 1e-9 relative."""
    scene = Scene(geometry, feedstock, 2e5)
    try:
        ratio = evaluate(scene).per_unit.peak_pressure_ratio
    except ModelRangeError:
        return
    if ratio < 1e100:
        assert_matches_reference(scene, rel=1e-9)
