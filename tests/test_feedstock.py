"""Feedstock stress ratios: Eqs. 28, 33, 57, 58, 81 and the Ketterhagen table."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from model import Feedstock, ModelInputError, internal_friction_from_dem_deg, psi_w
from model.feedstock import omega_rad, taper_coefficients


def test_psi_w_for_table_7_1_matches_a_hand_computation() -> None:
    """Table 7.1 (φ_w 0.291, φ_i 1.047 rad): Eq. 28 then Eq. 33 by hand; tolerance 1e-15."""
    phi_w, phi_i = 0.291, 1.047
    omega = math.asin(math.sin(phi_w) / math.sin(phi_i))
    k = math.sin(phi_i) * math.cos(omega - phi_w)
    expected = math.tan(phi_w) * (1 - k) / (1 + k)
    assert psi_w(phi_w, phi_i) == pytest.approx(expected, rel=1e-15)
    assert 0.0 < expected < math.tan(phi_w)  # the wall carries less shear than μ_w σ_zz


@given(st.floats(0.01, 1.2), st.floats(0.05, 1.5))
def test_script_b_equals_psi_at_zero_taper(phi_w: float, phi_i: float) -> None:
    """Eq. 58 at α = 0 equals Eq. 33 (MODEL_NOTES: ℬ = ψ_w), identity; tolerance 1e-12."""
    phi_w = min(phi_w, phi_i)
    _, b = taper_coefficients(phi_w, phi_i, 0.0)
    assert b == pytest.approx(psi_w(phi_w, phi_i), rel=1e-12, abs=1e-15)


def test_omega_is_right_angle_when_wall_as_rough_as_material() -> None:
    """Eq. 28 limit: sin φ_w = sin φ_i gives ω = 90° (the tangent point of the Mohr circle)."""
    assert omega_rad(0.8, 0.8) == pytest.approx(math.pi / 2, abs=1e-7)


def test_rough_wall_is_capped_at_internal_friction() -> None:
    """Nedderman treatment: φ_w > φ_i behaves exactly as φ_w = φ_i."""
    rough = Feedstock(wall_friction_angle_deg=55.0, internal_friction_angle_deg=45.0)
    assert rough.wall_friction_capped
    assert rough.effective_wall_friction_angle_rad == pytest.approx(math.radians(45.0))
    assert rough.psi_w == Feedstock(45.0, 45.0).psi_w
    assert math.isfinite(rough.psi_w)


def test_from_dem_uses_eq_81_and_the_table() -> None:
    """Eq. 81: φ_w = atan μ_pb; the Ketterhagen points inferred from the thesis: μ_pp 0.5 → 50°
    (Table 7.3 and §7.1 with Table 4.2's base μ_pp) and 0.7 → 60° (Table 7.1 with Table 4.3)."""
    fs = Feedstock.from_dem(mu_pb=0.4, mu_pp=0.5)
    assert fs.wall_friction_angle_deg == pytest.approx(math.degrees(math.atan(0.4)), rel=1e-15)
    assert fs.internal_friction_angle_deg == 50.0
    assert internal_friction_from_dem_deg(0.7) == 60.0  # Table 7.1's 1.047 rad


def test_the_extrapolated_corners_lie_on_the_line_through_the_inferred_points() -> None:
    """μ_pp 0.25 and 0.75 are not in the thesis: they extend the line through (0.5, 50°) and
    (0.7, 60°), i.e. 50° per unit μ_pp; exact in binary for these values."""
    slope = (60.0 - 50.0) / (0.7 - 0.5)
    for mu_pp in (0.25, 0.75):
        assert internal_friction_from_dem_deg(mu_pp) == pytest.approx(
            50.0 + slope * (mu_pp - 0.5), rel=1e-12)


@pytest.mark.parametrize("mu_pp", [0.1, 0.9, float("nan")])
def test_from_dem_outside_the_table_is_rejected(mu_pp: float) -> None:
    with pytest.raises(ModelInputError, match="mu_pp"):
        internal_friction_from_dem_deg(mu_pp)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"wall_friction_angle_deg": -1.0, "internal_friction_angle_deg": 50.0},
     "feedstock.wall_friction_angle_deg"),
    ({"wall_friction_angle_deg": 20.0, "internal_friction_angle_deg": 90.0},
     "feedstock.internal_friction_angle_deg"),
    ({"wall_friction_angle_deg": 20.0, "internal_friction_angle_deg": 0.0},
     "feedstock.internal_friction_angle_deg"),
    ({"wall_friction_angle_deg": 20.0, "internal_friction_angle_deg": 50.0, "walker_case": 0.0},
     "feedstock.walker_case"),
    ({"wall_friction_angle_deg": float("inf"), "internal_friction_angle_deg": 50.0},
     "feedstock.wall_friction_angle_deg"),
])
def test_invalid_feedstock_names_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ModelInputError) as caught:
        Feedstock(**kwargs)  # type: ignore[arg-type]
    assert caught.value.field == field
