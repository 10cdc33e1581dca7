"""The scene JSON format is strict: unknown fields and non-numbers are errors naming the field."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from model import ModelInputError, scene_from_dict

SCENE: dict[str, Any] = {
    "geometry": {"nodes": [{"x_m": 0, "case_radius_m": 0.038, "shaft_radius_m": 0.016},
                           {"x_m": 0.5, "case_radius_m": 0.038, "shaft_radius_m": 0.016}],
                 "hopper_end_m": 0.1, "flight_end_m": 0.3, "pitch_m": 0.0508,
                 "flight_thickness_m": 0.0064},
    "feedstock": {"wall_friction_angle_deg": 21.8, "internal_friction_angle_deg": 50},
    "backpressure_pa": 273000,
}


def scene_with(path: tuple[str | int, ...], value: object) -> dict[str, Any]:
    """SCENE with ``value`` set at ``path`` (a new key where the path ends in one)."""
    data = copy.deepcopy(SCENE)
    target: Any = data
    for part in path[:-1]:
        target = target[part]
    target[path[-1]] = value
    return data


def test_integers_are_accepted_where_floats_are_expected() -> None:
    scene = scene_from_dict(SCENE)
    assert scene.backpressure_pa == 273000.0 and isinstance(scene.backpressure_pa, float)
    assert scene.geometry.nodes[0].x_m == 0.0


@pytest.mark.parametrize(("path", "field"), [
    (("feedstock", "walkr_case"), "feedstock.walkr_case"),
    (("geometry", "pitchm"), "geometry.pitchm"),
    (("geometry", "nodes", 1, "shaft_radius"), "geometry.nodes[1].shaft_radius"),
    (("backpresure_pa",), "backpresure_pa"),
])
def test_a_misspelt_field_is_an_error_naming_its_path(path: tuple[str | int, ...],
                                                      field: str) -> None:
    """The issue's case: {"walkr_case": 2.0} used to run with the default 1.0."""
    with pytest.raises(ModelInputError) as caught:
        scene_from_dict(scene_with(path, 2.0))
    assert str(caught.value) == f"{field}: extra inputs are not permitted"


@pytest.mark.parametrize(("path", "value", "field"), [
    (("backpressure_pa",), "273000", "backpressure_pa"),
    (("backpressure_pa",), True, "backpressure_pa"),
    (("feedstock", "internal_friction_angle_deg"), "50", "feedstock.internal_friction_angle_deg"),
    (("feedstock", "walker_case"), False, "feedstock.walker_case"),
    (("geometry", "nodes", 0, "x_m"), False, "geometry.nodes[0].x_m"),
    (("geometry", "pitch_m"), "0.05", "geometry.pitch_m"),
    (("geometry", "pitch_m"), [0.05, True], "geometry.pitch_m[1]"),
    (("screw_speed_rad_s",), "5", "screw_speed_rad_s"),
])
def test_strings_and_booleans_are_not_numbers(path: tuple[str | int, ...], value: object,
                                              field: str) -> None:
    with pytest.raises(ModelInputError) as caught:
        scene_from_dict(scene_with(path, value))
    assert str(caught.value) == f"{field}: input should be a valid number"


def test_trailing_flight_must_be_a_boolean() -> None:
    with pytest.raises(ModelInputError, match=r"^trailing_flight: input should be a valid bool"):
        scene_from_dict(scene_with(("trailing_flight",), 1))
    assert scene_from_dict(scene_with(("trailing_flight",), False)).trailing_flight is False
