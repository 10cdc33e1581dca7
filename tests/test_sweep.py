"""The 27-case sweep (Table 4.2 design) and the sensitivities the thesis reports (§4.2, §7)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from conftest import variable_pitch_geometry
from model import (
    Feedstock,
    ModelInputError,
    Scene,
    demo_feedstock,
    demo_scene,
    evaluate,
    sweep_scene,
    thesis_sweep,
)
from model.sweep import SWEEP_MU_PB, with_pitch


def test_sweep_covers_the_27_cases() -> None:
    rows = thesis_sweep()
    assert len(rows) == 27
    assert len({(r.backpressure_pa, r.pitch_m, r.internal_friction_angle_deg) for r in rows}) == 27


def test_torque_is_linear_in_backpressure_and_falls_with_internal_friction() -> None:
    """§4.2.2 / MODEL_NOTES: torque rises linearly with backpressure (exact in the model), and
    the model's overprediction is worst at low φ_i (§7.4): torque falls as φ_i rises."""
    rows = {(r.backpressure_pa, r.pitch_m, r.internal_friction_angle_deg): r
            for r in thesis_sweep()}
    for (bp, pitch, phi), row in rows.items():
        if bp == 500e3:
            half = rows[(250e3, pitch, phi)].total_torque_nm
            assert row.total_torque_nm == pytest.approx(2 * half, rel=1e-12)
    for pitch in {k[1] for k in rows}:
        torques = [rows[(500e3, pitch, phi)].total_torque_nm for phi in (37.5, 50.0, 62.5)]
        assert torques[0] > torques[1] > torques[2]
        assert all(r.modified_total_torque_nm < r.total_torque_nm for r in rows.values())


def test_the_thesis_sweep_is_the_sweep_over_the_straight_demo() -> None:
    """The demo feedstock's φ_w is atan μ_pb (Eq. 81, μ_pb 0.4 of Table 4.2)."""
    assert demo_feedstock().wall_friction_angle_deg == math.degrees(math.atan(SWEEP_MU_PB))
    assert thesis_sweep() == sweep_scene(demo_scene("straight"))


@pytest.mark.parametrize("trailing", [True, False])
def test_a_scene_sweep_is_the_scene_evaluated_case_by_case(trailing: bool) -> None:
    """Every row equals evaluate() of the scene with that backpressure, pitch and φ_i (the
    scene's φ_w, Walker factors, trailing flight and screw start kept); 1e-12 relative."""
    base = demo_scene("converging")
    scene = dataclasses.replace(base, trailing_flight=trailing, screw_start="peak",
                                feedstock=Feedstock(25.0, 45.0, 0.9, 1.1))
    rows = sweep_scene(scene, (1e5, 3e5), (0.04, 0.06), (40.0, 55.0))
    assert [(r.backpressure_pa, r.pitch_m, r.internal_friction_angle_deg) for r in rows] == [
        (bp, p, phi) for bp in (1e5, 3e5) for p in (0.04, 0.06) for phi in (40.0, 55.0)]
    for row in rows:
        fs = Feedstock(25.0, row.internal_friction_angle_deg, 0.9, 1.1)
        geometry = dataclasses.replace(base.geometry, pitch_m=row.pitch_m)
        expected = evaluate(Scene(geometry, fs, row.backpressure_pa, trailing,
                                  screw_start="peak"))
        modified = evaluate(Scene(geometry, fs, row.backpressure_pa, False, screw_start="peak"))
        assert row.peak_pressure_pa == pytest.approx(expected.peak_pressure_pa, rel=1e-12)
        assert row.screw_torque_nm == pytest.approx(expected.torque.screw_nm, rel=1e-12)
        assert row.total_torque_nm == pytest.approx(expected.torque.total_nm, rel=1e-12)
        assert row.modified_total_torque_nm == pytest.approx(modified.torque.total_nm, rel=1e-12)
        if not trailing:
            assert row.total_torque_nm == row.modified_total_torque_nm


def test_a_per_node_pitch_is_scaled_so_its_first_value_is_the_sweep_pitch() -> None:
    geometry = variable_pitch_geometry()
    scene = Scene(geometry, Feedstock(21.8, 50.0), 1e5)
    (row,) = sweep_scene(scene, (2e5,), (0.03,), (50.0,))
    scaled = with_pitch(geometry, 0.03)
    assert isinstance(scaled.pitch_m, tuple) and isinstance(geometry.pitch_m, tuple)
    assert scaled.pitch_m[0] == 0.03 == row.pitch_m
    for new, old in zip(scaled.pitch_m, geometry.pitch_m, strict=True):
        assert new == pytest.approx(old * 0.03 / geometry.pitch_m[0], rel=1e-15)
    expected = evaluate(Scene(scaled, Feedstock(21.8, 50.0), 2e5))
    assert row.total_torque_nm == pytest.approx(expected.torque.total_nm, rel=1e-12)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"pitches_m": (0.05, 0.0)}, r"^pitches_m\[1\]: must be finite"),
    ({"backpressures_pa": (-1.0,)}, r"^backpressures_pa\[0\]"),
    ({"internal_friction_angles_deg": (50.0, 90.0)}, r"^internal_friction_angles_deg\[1\]"),
])
def test_a_bad_grid_value_names_itself(kwargs: dict[str, tuple[float, ...]], field: str) -> None:
    with pytest.raises(ModelInputError, match=field):
        sweep_scene(demo_scene(), **kwargs)


def test_an_empty_grid_gives_no_rows() -> None:
    assert sweep_scene(demo_scene(), backpressures_pa=()) == []
