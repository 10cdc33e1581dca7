"""Batch evaluation equals scene-by-scene evaluation and rejects bad elements by index."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import converging_plug_geometry, geometries, variable_pitch_geometry
from model import (
    Feedstock,
    Geometry,
    ModelInputError,
    ModelRangeError,
    Scene,
    WarningCode,
    evaluate,
    evaluate_batch,
)
from model.assembly import SCREW_STARTS, ScrewStart


@settings(max_examples=60)
@given(geometries(), st.lists(st.tuples(st.floats(1e3, 1e6), st.floats(5, 60), st.floats(25, 70),
                                        st.floats(0.6, 1.4)), min_size=1, max_size=8),
       st.booleans(), st.sampled_from(SCREW_STARTS))
def test_batch_equals_single_evaluations(geometry: Geometry, cases: list[tuple[float, ...]],
                                         trailing: bool, start: ScrewStart) -> None:
    """Same functions, one scene or many (model/assembly.py): 1e-12 relative."""
    bp, wall, internal, dc = (np.array(c) for c in zip(*cases, strict=True))
    try:
        batch = evaluate_batch(geometry, bp, wall, internal, dc, 1.0, trailing, start)
    except ModelRangeError:
        return
    for i, (b, w, phi, d) in enumerate(cases):
        single = evaluate(Scene(geometry, Feedstock(w, phi, d, 1.0), b, trailing,
                                screw_start=start))
        assert batch.peak_pressure_pa[i] == pytest.approx(single.peak_pressure_pa, rel=1e-12)
        assert batch.peak_x_m[i] == pytest.approx(single.peak_x_m, rel=1e-12)
        assert batch.total_torque_nm[i] == pytest.approx(single.torque.total_nm, rel=1e-12)
        assert batch.plug_torque_nm[i] == pytest.approx(single.torque.plug_nm, rel=1e-12,
                                                        abs=1e-300)
        flagged = {c for c in WarningCode.ALL if batch.has_warning(c)[i]}
        assert flagged == set(single.warning_codes)


def test_batch_broadcasts_a_scalar_feedstock_over_backpressures() -> None:
    b = evaluate_batch(variable_pitch_geometry(), np.linspace(0, 1e6, 11), 21.8, 50.0)
    assert b.total_torque_nm.shape == (11,)
    np.testing.assert_allclose(b.total_torque_nm, b.total_torque_nm[1] * np.arange(11),
                               rtol=1e-13)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"backpressure_pa": [1e5, -1.0]}, r"backpressure_pa\[1\]"),
    ({"wall_friction_angle_deg": [20.0, np.nan]}, r"wall_friction_angle_deg\[1\]"),
    ({"internal_friction_angle_deg": [95.0, 50.0]}, r"internal_friction_angle_deg\[0\]"),
    ({"walker_case": [1.0, 0.0]}, r"walker_case\[1\]"),
])
def test_bad_batch_element_names_its_index(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"backpressure_pa": [1e5, 2e5], "wall_friction_angle_deg": 20.0,
                               "internal_friction_angle_deg": 50.0, **kwargs}
    with pytest.raises(ModelInputError, match=field):
        evaluate_batch(converging_plug_geometry(5.0), **args)  # type: ignore[arg-type]


def test_batch_overflow_names_its_index() -> None:
    from conftest import straight_geometry

    with pytest.raises(ModelRangeError, match=r"peak_pressure_pa\[1\]"):
        evaluate_batch(straight_geometry(0.02, 0.0159, plug_m=20.0), 1e5, [5.0, 35.0], 40.0)


def test_a_batch_longer_than_a_chunk_is_the_same_batch() -> None:
    """evaluate_batch works through BATCH_CHUNK scenes at a time: a scene's result does not
    depend on its chunk (1e-12 relative, the taper panels differ by chunk), and an overflow is
    named by its index in the whole batch."""
    from conftest import straight_geometry
    from model.batch import BATCH_CHUNK

    n = 2 * BATCH_CHUNK + 3
    internal = np.linspace(30.0, 70.0, n)
    whole = evaluate_batch(converging_plug_geometry(5.0), 2e5, 21.8, internal)
    picks = [0, BATCH_CHUNK - 1, BATCH_CHUNK, n - 1]
    alone = evaluate_batch(converging_plug_geometry(5.0), 2e5, 21.8, internal[picks])
    np.testing.assert_allclose(whole.total_torque_nm[picks], alone.total_torque_nm, rtol=1e-12)
    np.testing.assert_array_equal(whole.warning_flags[picks], alone.warning_flags)
    wall = np.full(n, 5.0)
    wall[BATCH_CHUNK + 1] = 35.0
    with pytest.raises(ModelRangeError, match=rf"peak_pressure_pa\[{BATCH_CHUNK + 1}\]"):
        evaluate_batch(straight_geometry(0.02, 0.0159, plug_m=20.0), 1e5, wall, 40.0)


def test_an_empty_batch_is_empty() -> None:
    assert evaluate_batch(converging_plug_geometry(5.0), [], 21.8, 50.0).total_torque_nm.size == 0
