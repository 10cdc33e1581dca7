"""Sensitivity sweeps: the thesis' 27-case design (Table 4.2) over any scene.

The thesis' DEM runs vary three inputs over three values each (§4.2.1, Table 4.2): outlet forces
of 250, 500 and 1000 N (≈ 250, 500, 1000 kPa on the ≈ 1000 mm² outlet), pitches of 1.5" and 2"
and a third the text does not give (taken here as 2.5", evenly spaced), and μ_pp of 0.25, 0.5
and 0.75 (φ_i by the Ketterhagen table: 37.5°, 50°, 62.5°; 50° is inferred from Table 7.3, the
two corners are extrapolated, see :data:`model.feedstock.KETTERHAGEN_PHI_I_DEG`), with
μ_pb = 0.4 (φ_w = 21.8°).

:func:`sweep_scene` runs that grid (or any other) over a scene's geometry and feedstock;
:func:`thesis_sweep` is the sweep over the straight demo feeder.

>>> rows = thesis_sweep()
>>> len(rows), rows[0].backpressure_pa
(27, 250000.0)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from model.batch import check_elements, evaluate_batch
from model.chain import Scene
from model.demo import INCH_M, demo_scene
from model.feedstock import internal_friction_from_dem_deg
from model.geometry import Geometry

SWEEP_BACKPRESSURES_PA = (250e3, 500e3, 1000e3)
"""Backpressures of the thesis' DEM sweep [Pa] (outlet forces 250, 500, 1000 N)"""
SWEEP_PITCHES_M = (1.5 * INCH_M, 2.0 * INCH_M, 2.5 * INCH_M)
"""Screw pitches [m]: 1.5" and 2" from Table 4.2, 2.5" assumed (the third is not in the text)"""
SWEEP_MU_PP = (0.25, 0.5, 0.75)
"""DEM particle–particle friction coefficients of Table 4.2 [-]"""
SWEEP_MU_PB = 0.4
"""DEM particle–boundary friction coefficient of Table 4.2 [-]"""
SWEEP_INTERNAL_FRICTION_ANGLES_DEG = tuple(internal_friction_from_dem_deg(mu)
                                           for mu in SWEEP_MU_PP)
"""φ_i for :data:`SWEEP_MU_PP` by the Ketterhagen table: 37.5°, 50°, 62.5° [deg]"""


@dataclass(frozen=True, slots=True)
class SweepRow:
    """One case of the sweep."""

    backpressure_pa: float
    """Backpressure at the outlet [Pa]"""
    pitch_m: float
    """Screw pitch (for a per-node pitch, its first value) [m]"""
    internal_friction_angle_deg: float
    """Internal friction angle φ_i [deg]"""
    peak_pressure_pa: float
    """Peak pressure [Pa]"""
    plug_torque_nm: float
    """Plug-section torque [N·m]"""
    screw_torque_nm: float
    """Screw-section torque, with the trailing flight as the scene says [N·m]"""
    total_torque_nm: float
    """Total torque, with the trailing flight as the scene says [N·m]"""
    modified_total_torque_nm: float
    """Total torque without the trailing flight (Fig. 7.12) [N·m]"""


def with_pitch(geometry: Geometry, pitch_m: float) -> Geometry:
    """``geometry`` with pitch ``pitch_m`` [m]; a per-node pitch is scaled so that its first
    value becomes ``pitch_m`` (the screw keeps its pitch profile, at another scale).

    >>> from model.demo import demo_geometry
    >>> g = with_pitch(demo_geometry((0.06, 0.06, 0.05, 0.04, 0.04)), 0.03)
    >>> g.pitch_m
    (0.03, 0.03, 0.025, 0.02, 0.02)
    """
    pitch = geometry.pitch_m
    if isinstance(pitch, tuple):
        scale = pitch_m / pitch[0]
        return dataclasses.replace(geometry, pitch_m=(pitch_m, *(p * scale for p in pitch[1:])))
    return dataclasses.replace(geometry, pitch_m=pitch_m)


def sweep_scene(
    scene: Scene,
    backpressures_pa: Sequence[float] = SWEEP_BACKPRESSURES_PA,
    pitches_m: Sequence[float] = SWEEP_PITCHES_M,
    internal_friction_angles_deg: Sequence[float] = SWEEP_INTERNAL_FRICTION_ANGLES_DEG,
) -> list[SweepRow]:
    """Evaluate every combination of backpressure [Pa], pitch [m] and internal friction angle
    [deg] over the scene's geometry (pitch replaced, see :func:`with_pitch`), with the scene's
    wall friction, Walker factors, trailing-flight choice and screw start.

    Rows are ordered by backpressure, then pitch, then φ_i, each in the order given. Defaults:
    the thesis' 27-case design (module docstring). The scene's own backpressure and screw speed
    are not used. A bad grid value raises :class:`~model.errors.ModelInputError` naming it, e.g.
    ``pitches_m[1]``.

    >>> rows = sweep_scene(demo_scene("converging"), (1e5, 2e5), (0.05,), (40.0, 50.0, 60.0))
    >>> len(rows), rows[-1].backpressure_pa, rows[-1].internal_friction_angle_deg
    (6, 200000.0, 60.0)
    """
    grid = [np.asarray(v, dtype=float).reshape(-1) for v in
            (backpressures_pa, pitches_m, internal_friction_angles_deg)]
    check_elements("backpressures_pa", grid[0], grid[0] >= 0.0, ">= 0")
    check_elements("pitches_m", grid[1], grid[1] > 0.0, "> 0")
    check_elements("internal_friction_angles_deg", grid[2], (grid[2] > 0.0) & (grid[2] < 90.0),
                   "in (0, 90)")
    pressures, pitches, angles = (list(v.tolist()) for v in grid)
    if not (pressures and pitches and angles):
        return []
    bps = [bp for bp in pressures for _ in angles]
    phis = angles * len(pressures)
    fs = scene.feedstock
    by_pitch = {}
    for pitch in pitches:
        geometry = with_pitch(scene.geometry, pitch)
        by_pitch[pitch] = [evaluate_batch(geometry, bps, fs.wall_friction_angle_deg, phis,
                                          fs.walker_case, fs.walker_shaft, trailing,
                                          scene.screw_start)
                           for trailing in (scene.trailing_flight, False)]
    rows = []
    for b, bp in enumerate(pressures):
        for pitch in pitches:
            main, modified = by_pitch[pitch]
            for a, phi in enumerate(angles):
                i = b * len(angles) + a
                rows.append(SweepRow(bp, pitch, phi, float(main.peak_pressure_pa[i]),
                                     float(main.plug_torque_nm[i]),
                                     float(main.screw_torque_nm[i]),
                                     float(main.total_torque_nm[i]),
                                     float(modified.total_torque_nm[i])))
    return rows


def thesis_sweep() -> list[SweepRow]:
    """The 27 cases over the straight demo feeder with μ_pb = 0.4 (φ_w = atan 0.4, Eq. 81);
    rows ordered by backpressure, then pitch, then φ_i."""
    scene = demo_scene("straight")
    wall = math.degrees(math.atan(SWEEP_MU_PB))
    feedstock = dataclasses.replace(scene.feedstock, wall_friction_angle_deg=wall)
    return sweep_scene(dataclasses.replace(scene, feedstock=feedstock))
