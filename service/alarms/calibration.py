"""Per-feeder calibration: the ratio k of measured to model torque over a healthy window.

The raw model overpredicts torque (up to 10× in the thesis), so every model-based band is
relative to k: the median over the window's buckets of mean measured screw torque / (model
torque per Pa × mean reactor pressure), with its spread (1.4826 × median absolute deviation,
relative to k) — robust to the odd bad bucket.
"""

from __future__ import annotations

import statistics

from sqlalchemy.orm import Session

from core.channels import BY_NAME
from core.clock import now_us
from service.errors import FieldProblem, InvalidInputError, MissingInputError
from service.feeders import get_feeder
from service.predictions import unit_for
from service.readings import bucketed
from service.tables import CalibrationRow

MIN_BUCKETS = 5
"""Fewest buckets with both torque and reactor pressure a calibration accepts"""


def bucket_ratios(session: Session, feeder_id: int, start_us: int, end_us: int,
                  bucket_us: int) -> list[float]:
    """Measured / model torque per bucket holding both torque and reactor pressure."""
    conn = session.connection()
    torque = bucketed(conn, feeder_id, BY_NAME["screw_torque_nm"].code, start_us, end_us,
                      bucket_us)
    pressure = {b.start_us: b.mean for b in bucketed(
        conn, feeder_id, BY_NAME["reactor_pressure_pa"].code, start_us, end_us, bucket_us)}
    ratios = []
    for b in torque:
        p = pressure.get(b.start_us)
        if p is None or p <= 0:
            continue
        unit, _, _ = unit_for(session, feeder_id, b.start_us)
        predicted = unit.torque.total_nm * p
        if predicted > 0 and b.mean > 0:
            ratios.append(b.mean / predicted)
    return ratios


def calibrate(session: Session, feeder_id: int, start_us: int, end_us: int, bucket_us: int,
              actor: str) -> CalibrationRow:
    """Compute and store a calibration from the window's readings."""
    get_feeder(session, feeder_id)
    try:
        ratios = bucket_ratios(session, feeder_id, start_us, end_us, bucket_us)
    except MissingInputError as error:
        raise InvalidInputError([FieldProblem("body.start", str(error))]) from None
    if len(ratios) < MIN_BUCKETS:
        raise InvalidInputError([FieldProblem("body.start", f"the window holds {len(ratios)} "
                                              f"buckets with both screw_torque_nm and "
                                              f"reactor_pressure_pa; at least {MIN_BUCKETS} "
                                              "are needed")])
    k = statistics.median(ratios)
    spread = 1.4826 * statistics.median(abs(r - k) for r in ratios) / k
    row = CalibrationRow(feeder_id=feeder_id, k=k, spread=spread, samples=len(ratios),
                         start_us=start_us, end_us=end_us, accepted_by=actor,
                         created_us=now_us())
    session.add(row)
    session.flush()
    return row
