"""The thesis' 27-case sensitivity sweep (Table 4.2): 3 backpressures × 3 pitches × 3 φ_i.

The DEM runs set outlet forces of 250, 500 and 1000 N (≈ 250, 500, 1000 kPa on the ≈ 1000 mm²
outlet), pitches of 1.5" and 2" and a third the text does not give (taken here as 2.5", evenly
spaced), and μ_pp of 0.25, 0.5 and 0.75 (φ_i by the Ketterhagen table: 37.5°, 50°, 62.5°; 50° is
inferred from Table 7.3, the two corners are extrapolated, see
:data:`model.feedstock.KETTERHAGEN_PHI_I_DEG`), with
μ_pb = 0.4 (φ_w = 21.8°). The geometry is the demo feeder's, with the pitch changed.

>>> rows = thesis_sweep()
>>> len(rows), rows[0].backpressure_pa
(27, 250000.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from model.batch import evaluate_batch
from model.demo import INCH_M, demo_geometry
from model.feedstock import internal_friction_from_dem_deg

SWEEP_BACKPRESSURES_PA = (250e3, 500e3, 1000e3)
SWEEP_PITCHES_M = (1.5 * INCH_M, 2.0 * INCH_M, 2.5 * INCH_M)
SWEEP_MU_PP = (0.25, 0.5, 0.75)
SWEEP_MU_PB = 0.4


@dataclass(frozen=True, slots=True)
class SweepRow:
    """One case of the sweep."""

    backpressure_pa: float
    """Backpressure at the outlet [Pa]"""
    pitch_m: float
    """Screw pitch [m]"""
    internal_friction_angle_deg: float
    """Internal friction angle φ_i [deg]"""
    peak_pressure_pa: float
    """Peak pressure [Pa]"""
    plug_torque_nm: float
    """Plug-section torque [N·m]"""
    screw_torque_nm: float
    """Screw-section torque, thesis model [N·m]"""
    total_torque_nm: float
    """Total torque, thesis model [N·m]"""
    modified_total_torque_nm: float
    """Total torque without the trailing flight (Fig. 7.12) [N·m]"""


def thesis_sweep() -> list[SweepRow]:
    """Evaluate the 27 cases; rows ordered by backpressure, then pitch, then φ_i."""
    wall = math.degrees(math.atan(SWEEP_MU_PB))
    angles = [internal_friction_from_dem_deg(mu) for mu in SWEEP_MU_PP]
    cases = [(bp, phi) for bp in SWEEP_BACKPRESSURES_PA for phi in angles]
    bps = [c[0] for c in cases]
    phis = [c[1] for c in cases]
    by_pitch = {}
    for pitch in SWEEP_PITCHES_M:
        geometry = demo_geometry(pitch)
        by_pitch[pitch] = (evaluate_batch(geometry, bps, wall, phis),
                           evaluate_batch(geometry, bps, wall, phis, trailing_flight=False))
    rows = []
    for i, (bp, phi) in enumerate(cases):
        for pitch in SWEEP_PITCHES_M:
            full, modified = by_pitch[pitch]
            rows.append(SweepRow(bp, pitch, phi, float(full.peak_pressure_pa[i]),
                                 float(full.plug_torque_nm[i]), float(full.screw_torque_nm[i]),
                                 float(full.total_torque_nm[i]),
                                 float(modified.total_torque_nm[i])))
    rows.sort(key=lambda r: (r.backpressure_pa, r.pitch_m, r.internal_friction_angle_deg))
    return rows
