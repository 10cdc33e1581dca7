"""Batch evaluation: many scenes over one geometry in a few numpy array operations.

Backpressure and feedstock properties are arrays (broadcast against each other); the geometry is
compiled once. The plug's closed form needs only products of the geometry's Λ integrals with the
feedstock coefficients, so the cost per scene is a few dozen flops
(see ``docs/benchmarks/model_bench.md``).

>>> import numpy as np
>>> from model.demo import demo_geometry
>>> b = evaluate_batch(demo_geometry(), backpressure_pa=[1e5, 2e5],
...                    wall_friction_angle_deg=21.8, internal_friction_angle_deg=50.0)
>>> bool(np.isclose(b.total_torque_nm[1], 2 * b.total_torque_nm[0], rtol=1e-14))
True
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from model.assembly import (
    CompiledGeometry,
    ScrewStart,
    check_screw_start,
    compile_geometry,
    solve,
)
from model.diagnostics import warning_bit
from model.errors import ModelInputError
from model.geometry import Geometry

Array = npt.NDArray[np.float64]

__all__ = ["BATCH_CHUNK", "BatchResult", "check_elements", "evaluate_batch", "warning_bit"]

BATCH_CHUNK = 8192
"""Scenes evaluated together by :func:`evaluate_batch`: arrays of this length stay in cache,
and the geometry products (tiny inner dimension) stay below OpenBLAS' threading threshold, so
that a large batch neither streams through memory nor spins threads against other processes
on a shared machine (measured: 2–4× faster under load than one pass over 100,000 scenes)"""


@dataclass(frozen=True)
class BatchResult:
    """Results for N scenes, each field an array of shape (N,)."""

    backpressure_pa: Array
    """Backpressure at the plug outlet [Pa]"""
    peak_pressure_pa: Array
    """Largest solid pressure [Pa]"""
    peak_x_m: Array
    """Where the peak sits [m]"""
    flight_end_pressure_pa: Array
    """Pressure at the end of the flights [Pa]"""
    plug_torque_nm: Array
    """Plug-section (shaft) torque [N·m]"""
    screw_torque_nm: Array
    """Screw-section torque, all faces [N·m]"""
    warning_flags: npt.NDArray[np.int64]
    """Bitmask of warning codes per scene (see :func:`warning_bit`)"""
    screw_start: str = "flight_end"
    """Which pressure the screw section started from (``flight_end`` or ``peak``)"""

    @property
    def total_torque_nm(self) -> Array:
        """Total torque [N·m]"""
        return self.plug_torque_nm + self.screw_torque_nm

    def has_warning(self, code: str) -> npt.NDArray[np.bool_]:
        """Which scenes carry the warning ``code``."""
        carried: npt.NDArray[np.bool_] = (self.warning_flags & warning_bit(code)) != 0
        return carried


def evaluate_batch(
    geometry: Geometry,
    backpressure_pa: npt.ArrayLike,
    wall_friction_angle_deg: npt.ArrayLike,
    internal_friction_angle_deg: npt.ArrayLike,
    walker_case: npt.ArrayLike = 1.0,
    walker_shaft: npt.ArrayLike = 1.0,
    trailing_flight: bool = True,
    screw_start: ScrewStart = "flight_end",
) -> BatchResult:
    """Evaluate the closed-form model for arrays of backpressures [Pa] and feedstock properties
    (friction angles [deg], Walker factors [-]) over one geometry.

    ``trailing_flight`` and ``screw_start`` are :class:`~model.chain.Scene`'s options, for every
    scene of the batch. Inputs broadcast to a common 1-D shape. A bad element raises
    :class:`~model.errors.ModelInputError` naming its index; a scene whose pressure would
    overflow raises :class:`~model.errors.ModelRangeError` naming its index.
    """
    sigma, wall, internal, dc, ds = (np.atleast_1d(np.asarray(a, dtype=float)) for a in
                                     np.broadcast_arrays(backpressure_pa, wall_friction_angle_deg,
                                                         internal_friction_angle_deg,
                                                         walker_case, walker_shaft))
    if sigma.ndim != 1:
        raise ModelInputError("backpressure_pa", f"inputs must broadcast to 1-D, got {sigma.shape}")
    check_elements("backpressure_pa", sigma, sigma >= 0.0, ">= 0")
    check_elements("wall_friction_angle_deg", wall, (wall >= 0.0) & (wall < 90.0), "in [0, 90)")
    check_elements("internal_friction_angle_deg", internal, (internal > 0.0) & (internal < 90.0),
                   "in (0, 90)")
    check_elements("walker_case", dc, dc > 0.0, "> 0")
    check_elements("walker_shaft", ds, ds > 0.0, "> 0")
    start = check_screw_start(screw_start)
    compiled = compile_geometry(geometry)
    parts = [_chunk(compiled, sigma[first:first + BATCH_CHUNK], wall[first:first + BATCH_CHUNK],
                    internal[first:first + BATCH_CHUNK], dc[first:first + BATCH_CHUNK],
                    ds[first:first + BATCH_CHUNK], trailing_flight, start, first)
             for first in range(0, max(sigma.size, 1), BATCH_CHUNK)]
    peak, x_peak, flight_end, plug, screw, flags = (
        np.concatenate(field) if len(parts) > 1 else field[0] for field in zip(*parts, strict=True))
    return BatchResult(sigma, peak, x_peak, flight_end, plug, screw, flags, start)


def _chunk(compiled: CompiledGeometry, sigma: Array, wall: Array, internal: Array, dc: Array,
           ds: Array, trailing_flight: bool, screw_start: ScrewStart,
           first_index: int) -> tuple[npt.NDArray[Any], ...]:
    """BatchResult's arrays after the backpressure for one chunk of scenes, ``first_index`` the
    first one's index."""
    assembly = solve(compiled, wall, internal, dc, ds, sigma, trailing_flight, screw_start,
                     first_index)
    plug = assembly.plug
    return (sigma * np.exp(plug.ln_peak), np.asarray(plug.x_peak_m),
            sigma * plug.flight_end_ratio, sigma * assembly.plug_shaft_nm_per_pa,
            sigma * assembly.screw_nm_per_pa, compiled.warning_bits | assembly.scene_flags)


def check_elements(field: str, values: Array, ok: npt.NDArray[np.bool_], rule: str) -> None:
    """Raise a :class:`~model.errors.ModelInputError` naming ``field[i]`` for the first element
    that is not finite or not ``ok`` (``rule`` says what ``ok`` means).

    >>> check_elements("pitches_m", np.array([0.05, 0.0]), np.array([True, False]), "> 0")
    Traceback (most recent call last):
    ...
    model.errors.ModelInputError: pitches_m[1]: must be finite and > 0, got 0.0
    """
    bad = ~(np.isfinite(values) & ok)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ModelInputError(f"{field}[{i}]", f"must be finite and {rule}, got {values[i]}")
