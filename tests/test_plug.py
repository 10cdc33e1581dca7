"""Plug pressure (Eqs. 40-42, 59): thesis cases, limits and invariants."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import converging_plug_geometry, straight_geometry
from model import Feedstock, Scene, WarningCode, evaluate, psi_w
from model.feedstock import taper_coefficients


def test_table_7_1_straight_plug_growth_rate_is_eq_42() -> None:
    """Table 7.1 inputs in a straight annulus: g = 2ψ_w(D_c R_c + D_s R_s)/(R_c² − R_s²) (Eq. 42)
    and the pressure ratio is exp(g L) (Eq. 42 integrated); tolerance 1e-13."""
    rc, rs, plug = 0.0245, 0.0159, 0.17
    phi_w_deg, phi_i_deg = math.degrees(0.291), math.degrees(1.047)
    result = evaluate(Scene(straight_geometry(rc, rs, plug), Feedstock(phi_w_deg, phi_i_deg),
                            99e3))
    g = 2 * psi_w(0.291, 1.047) * (rc + rs) / (rc**2 - rs**2)
    (piece,) = result.plug_pieces
    assert piece.growth_down_per_m == pytest.approx(g, rel=1e-13)
    assert piece.growth_up_per_m == pytest.approx(g, rel=1e-13)
    assert result.peak_pressure_pa == pytest.approx(99e3 * math.exp(g * plug), rel=1e-13)
    assert result.psi_w == pytest.approx(psi_w(0.291, 1.047), rel=1e-13)


def test_straight_plug_peaks_above_backpressure_at_the_flight_end() -> None:
    """§5 / Fig. 5.1: in a straight plug the peak exceeds the backpressure, at the flight end."""
    result = evaluate(Scene(straight_geometry(), Feedstock(21.8, 50.0), 273e3))
    assert result.peak_pressure_pa > result.backpressure_pa
    assert result.peak_x_m == 0.33
    assert not result.warnings


def eq59_growth(phi_w: float, phi_i: float, alpha: float, rc: float, rs: float) -> float:
    """Eq. 59's g written out in the test, D_c = D_s = 1."""
    a, b = taper_coefficients(phi_w, phi_i, alpha)
    t = math.tan(alpha)
    return float(2 * (a * rc * t + b * rc + psi_w(phi_w, phi_i) * rs - rc * t)
                 / (rc**2 - rs**2))


@pytest.mark.parametrize(("phi_w", "phi_i"), [(0.291, 1.134), (0.381, 0.873), (0.381, 1.134)])
def test_converging_growth_is_negative_for_tables_7_2_and_7_3(phi_w: float, phi_i: float) -> None:
    """§7.1, Figs. 7.4-7.8: with Table 7.2/7.3 inputs the area term of Eq. 59 wins in the taper,
    so g < 0 (pressure falls upstream); the model warns and keeps the value."""
    geometry = converging_plug_geometry(alpha_deg=10.0)
    result = evaluate(Scene(geometry, Feedstock(math.degrees(phi_w), math.degrees(phi_i)), 36e3))
    taper = result.plug_pieces[1]
    assert taper.taper_half_angle_deg == pytest.approx(10.0)
    expected = eq59_growth(phi_w, phi_i, math.radians(10.0), 0.0245, 0.0159)
    assert taper.growth_down_per_m == pytest.approx(expected, rel=1e-12)
    assert taper.growth_down_per_m < 0 and taper.growth_up_per_m < 0
    assert taper.pressure_ratio < 1.0
    assert WarningCode.PRESSURE_FALLS_UPSTREAM in result.warning_codes
    assert math.isfinite(result.peak_pressure_pa)


def test_eq_59_tends_to_eq_42_as_the_taper_vanishes() -> None:
    """MODEL_NOTES: Eq. 59 → Eq. 42 as α → 0; the gap closes linearly in α (first order)."""
    straight = evaluate(Scene(converging_plug_geometry(0.0), Feedstock(21.8, 50.0), 1e5))
    gaps = []
    for alpha in (1e-2, 1e-3, 1e-4, 1e-5):
        tapered = evaluate(Scene(converging_plug_geometry(alpha), Feedstock(21.8, 50.0), 1e5))
        gaps.append(abs(tapered.peak_pressure_pa / straight.peak_pressure_pa - 1))
    assert gaps[-1] < 1e-5
    ratios = [a / b for a, b in itertools.pairwise(gaps)]
    assert all(8.0 < r < 12.0 for r in ratios)  # first-order convergence, factor 10 per step


@given(st.floats(0.0, 1e-6))
def test_closed_form_is_continuous_through_zero_taper(alpha_deg: float) -> None:
    """log1p(y)/y is evaluated stably near y = 0: no jump between Eq. 42 and Eq. 59."""
    straight = evaluate(Scene(converging_plug_geometry(0.0), Feedstock(21.8, 50.0), 1e5))
    tapered = evaluate(Scene(converging_plug_geometry(alpha_deg), Feedstock(21.8, 50.0), 1e5))
    assert tapered.peak_pressure_pa == pytest.approx(straight.peak_pressure_pa, rel=1e-6)


def test_profile_follows_the_exponential_in_a_straight_plug() -> None:
    """Eq. 42 along the plug: σ(x) = σ_out exp(g (L − x)) at every profile point; 1e-13."""
    result = evaluate(Scene(straight_geometry(0.0245, 0.0159), Feedstock(21.8, 50.0), 2e5))
    p = result.profile
    plug = np.array([s == "plug" for s in p.section])
    g = result.plug_pieces[0].growth_down_per_m
    expected = 2e5 * np.exp(g * (0.5 - p.x_m[plug]))
    np.testing.assert_allclose(p.pressure_pa[plug], expected, rtol=1e-13)


def test_peak_inside_a_taper_is_found_exactly() -> None:
    """A narrow converging annulus where g changes sign inside the taper: g > 0 near the outlet
    end, < 0 upstream, so ln σ peaks where Eq. 59's numerator is zero. Limit case derived here:
    the numerator a_c R_c + a_s R_s is linear in z, so its root is the peak; tolerance 1e-12."""
    geometry = converging_plug_geometry(alpha_deg=6.0, taper_m=0.1, outlet_case_m=0.0215,
                                        shaft_m=0.020)
    result = evaluate(Scene(geometry, Feedstock(21.8, 50.0), 1e5))
    assert WarningCode.PEAK_NOT_AT_FLIGHT_END in result.warning_codes
    taper = result.plug_pieces[1]
    assert taper.growth_down_per_m > 0 > taper.growth_up_per_m
    # root of the linear numerator, with the thesis' coefficients written out
    alpha = math.radians(6.0)
    phi_w, phi_i = math.radians(21.8), math.radians(50.0)
    a, b = taper_coefficients(phi_w, phi_i, alpha)
    t = math.tan(alpha)
    a_c, a_s = 2 * (a * t + b - t), 2 * psi_w(phi_w, phi_i)
    rc_root = -a_s * 0.020 / a_c
    x_root = 0.43 - (rc_root - 0.0215) / t
    assert result.peak_x_m == pytest.approx(x_root, rel=1e-12)
    assert result.peak_pressure_pa >= result.profile.pressure_pa.max() * (1 - 1e-14)
    assert result.peak_pressure_pa > result.flight_end_pressure_pa


@settings(max_examples=25)
@given(st.floats(0.5, 30.0), st.floats(5.0, 40.0), st.floats(25.0, 70.0))
def test_modified_model_has_lower_torque(alpha_deg: float, phi_w: float, phi_i: float) -> None:
    """Fig. 7.12: dropping the trailing flight lowers the torque by exactly the trailing term."""
    geometry = converging_plug_geometry(alpha_deg)
    thesis = evaluate(Scene(geometry, Feedstock(phi_w, phi_i), 2e5, trailing_flight=True))
    modified = evaluate(Scene(geometry, Feedstock(phi_w, phi_i), 2e5, trailing_flight=False))
    assert modified.torque.total_nm < thesis.torque.total_nm
    assert modified.torque.screw_trailing_flight_nm == 0.0
    assert thesis.torque.total_nm - modified.torque.total_nm == pytest.approx(
        thesis.torque.screw_trailing_flight_nm, rel=1e-12)
