"""Calibrating a feeder over a healthy window of its stored readings (the API's
``POST /v1/feeders/{id}/calibration``).

The ratio per bucket and the fit are :mod:`service.alarms.band`'s pure functions, which the
engine's calibration from the first healthy seconds uses too: k = median over the window's
buckets of mean measured screw torque / (model torque per Pa × mean reactor pressure), spread
1.4826 × MAD / k. A calibration holds from the end of its window, in event time.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from core.channels import BY_NAME
from core.clock import from_us, now_us
from service.alarms.band import MIN_BUCKETS, fit_ratios, ratio_of
from service.errors import FieldProblem, InvalidInputError, MissingInputError
from service.feeders import get_feeder
from service.predictions import unit_for
from service.readings import bucketed
from service.tables import CalibrationRow


def bucket_ratios(session: Session, feeder_id: int, start_us: int, end_us: int,
                  bucket_us: int) -> list[float]:
    """Measured / model torque per bucket holding both torque and reactor pressure (the
    feedstock holding at each bucket's start)."""
    conn = session.connection()
    torque = bucketed(conn, feeder_id, BY_NAME["screw_torque_nm"].code, start_us, end_us,
                      bucket_us)
    pressure = {b.start_us: b.mean for b in bucketed(
        conn, feeder_id, BY_NAME["reactor_pressure_pa"].code, start_us, end_us, bucket_us)}
    ratios = []
    for b in torque:
        p = pressure.get(b.start_us)
        if p is None:
            continue
        unit, _, _ = unit_for(session, feeder_id, b.start_us)
        ratio = ratio_of(b.mean, p, unit.torque.total_nm)
        if ratio is not None:
            ratios.append(ratio)
    return ratios


def calibrate(session: Session, feeder_id: int, start_us: int, end_us: int, bucket_us: int,
              actor: str) -> CalibrationRow:
    """Compute and store a calibration from the window's readings; it holds from ``end_us``."""
    get_feeder(session, feeder_id)
    if start_us >= end_us:
        raise InvalidInputError([FieldProblem(
            "body.start", f"must be before body.end: the window {from_us(start_us).isoformat()}"
            f" … {from_us(end_us).isoformat()} starts after it ends")])
    try:
        ratios = bucket_ratios(session, feeder_id, start_us, end_us, bucket_us)
    except MissingInputError as error:
        raise InvalidInputError([FieldProblem("body.start", str(error))]) from None
    fit = fit_ratios(ratios)
    if fit is None:
        raise InvalidInputError([FieldProblem("body.start", f"the window holds {len(ratios)} "
                                              f"buckets with both screw_torque_nm and "
                                              f"reactor_pressure_pa; at least {MIN_BUCKETS} "
                                              "are needed")])
    row = CalibrationRow(feeder_id=feeder_id, k=fit.k, spread=fit.spread, samples=fit.samples,
                         start_us=start_us, end_us=end_us, accepted_by=actor,
                         created_us=now_us(), kind="calibration", effective_us=end_us, note="")
    session.add(row)
    session.flush()
    return row
