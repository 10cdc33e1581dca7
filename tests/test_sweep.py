"""The 27-case sweep (Table 4.2 design) and the sensitivities the thesis reports (§4.2, §7)."""

from __future__ import annotations

import pytest

from model import thesis_sweep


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
