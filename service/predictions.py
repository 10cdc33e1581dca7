"""The model evaluated for a feeder at a time: its feedstock then, the reactor pressure then.

The model is linear in the backpressure, so the service evaluates it once per (geometry,
feedstock, model variant) at 1 Pa and scales: a new reactor-pressure reading never recomputes
the model, and the same scene is never computed twice in a row.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

from sqlalchemy.orm import Session

from core.channels import REACTOR_PRESSURE, SCREW_TORQUE
from core.clock import from_us
from model import Feedstock, Geometry, ModelResult, Scene, evaluate
from service.errors import MissingInputError
from service.feeders import (
    feeder_at,
    get_feeder,
    get_feedstock,
    model_feedstock,
    model_geometry,
)
from service.readings import StoredPoint, bucketed, latest_at
from service.schemas import (
    FeedstockRef,
    HistoryPoint,
    PredictionHistoryPublic,
    PredictionPublic,
    ProfilePublic,
    ScaledResultPublic,
    TorqueBreakdownPublic,
    TorquePublic,
    WarningPublic,
)


@lru_cache(maxsize=1024)
def unit_result(geometry: Geometry, feedstock: Feedstock, trailing_flight: bool) -> ModelResult:
    """The model at a backpressure of 1 Pa: every figure per pascal (cached by inputs)."""
    return evaluate(Scene(geometry, feedstock, 1.0, trailing_flight))


def scaled_result(unit: ModelResult, backpressure_pa: float) -> ScaledResultPublic:
    """The model result at ``backpressure_pa`` [Pa] from the per-pascal one (exact: linear)."""
    sigma = max(backpressure_pa, 0.0)
    t = unit.torque.scaled(sigma)
    profile = unit.profile
    return ScaledResultPublic(
        backpressure_pa=sigma, peak_pressure_pa=unit.peak_pressure_pa * sigma,
        peak_x_m=unit.peak_x_m, flight_end_pressure_pa=unit.flight_end_pressure_pa * sigma,
        torque_nm=TorquePublic(plug=t.plug_nm, screw=t.screw_nm, total=t.total_nm),
        torque_breakdown_nm=TorqueBreakdownPublic(**t.as_dict()),
        torque_nm_per_pa=unit.torque.total_nm, peak_pressure_ratio=unit.peak_pressure_pa,
        profile=ProfilePublic(
            x_m=profile.x_m.tolist(), pressure_pa=(profile.pressure_pa * sigma).tolist(),
            torque_per_length_nm_per_m=(profile.torque_per_length_nm_per_m * sigma).tolist(),
            section=list(profile.section)),
        warnings=[WarningPublic(**w.as_dict()) for w in unit.warnings])


@dataclass(frozen=True)
class Prediction:
    """The model for a feeder at a time (per pascal, with the reactor pressure then)."""

    feeder_id: int
    at_us: int
    """When the prediction is for [µs]"""
    feedstock_id: int
    feedstock_name: str
    reactor_pressure_pa: float
    """Latest reactor pressure at ``at_us`` [Pa]"""
    reactor_pressure_us: int
    """When it was read [µs]"""
    unit: ModelResult
    """The model at 1 Pa"""

    @property
    def torque_nm(self) -> float:
        """Raw model torque at the reactor pressure [N·m]"""
        return self.unit.torque.total_nm * max(self.reactor_pressure_pa, 0.0)

    def public(self) -> PredictionPublic:
        return PredictionPublic(
            feeder_id=self.feeder_id, at=from_us(self.at_us),
            feedstock=FeedstockRef(id=self.feedstock_id, name=self.feedstock_name),
            reactor_pressure_pa=self.reactor_pressure_pa,
            reactor_pressure_time=from_us(self.reactor_pressure_us),
            result=scaled_result(self.unit, self.reactor_pressure_pa))


def unit_for(session: Session, feeder_id: int, at_us: int) -> tuple[ModelResult, int, str]:
    """The per-pascal model result for the feeder's feedstock at ``at_us``."""
    feeder, assignment, feedstock = feeder_at(session, feeder_id, at_us)
    if assignment is None:
        raise MissingInputError(f"feeder {feeder_id} has no feedstock at "
                                f"{from_us(at_us).isoformat()}: assign one with POST "
                                f"/v1/feeders/{feeder_id}/feedstock")
    if feedstock is None:
        feedstock = get_feedstock(session, assignment.feedstock_id)
    unit = unit_result(model_geometry(feeder), model_feedstock(feedstock), feeder.trailing_flight)
    return unit, feedstock.id, feedstock.name


def predict(session: Session, feeder_id: int, at_us: int,
            latest: Mapping[int, StoredPoint] | None = None) -> Prediction:
    """The model for a feeder at ``at_us``: raises :class:`MissingInputError` naming what is
    missing (a feedstock, or a reactor_pressure_pa reading at or before that time).
    ``latest``: the latest reading per channel code at ``at_us``, when the caller has it."""
    unit, feedstock_id, name = unit_for(session, feeder_id, at_us)
    pressure = latest.get(REACTOR_PRESSURE.code) if latest is not None else \
        latest_at(session.connection(), feeder_id, REACTOR_PRESSURE.code, at_us)
    if pressure is None:
        raise MissingInputError(f"feeder {feeder_id} has no reactor_pressure_pa reading at or "
                                f"before {from_us(at_us).isoformat()}: post one to /v1/readings")
    if not math.isfinite(unit.torque.total_nm * max(pressure.value, 0.0)):
        raise MissingInputError("prediction overflows; check the feedstock")
    return Prediction(feeder_id, at_us, feedstock_id, name, pressure.value, pressure.ts_us, unit)


def prediction_history(session: Session, feeder_id: int, start_us: int, end_us: int,
                       bucket_us: int) -> PredictionHistoryPublic:
    """Measured against raw-model screw torque, bucket by bucket (mean reactor pressure of
    the bucket, feedstock holding at its start)."""
    get_feeder(session, feeder_id)
    conn = session.connection()
    torque = bucketed(conn, feeder_id, SCREW_TORQUE.code, start_us, end_us, bucket_us)
    pressure = {b.start_us: b.mean for b in bucketed(conn, feeder_id, REACTOR_PRESSURE.code,
                                                     start_us, end_us, bucket_us)}
    points = []
    for b in torque:
        p = pressure.get(b.start_us)
        predicted = _predicted_torque(session, feeder_id, b.start_us, p)
        points.append(HistoryPoint(
            start=from_us(b.start_us), measured_torque_nm=b.mean, count=b.count,
            reactor_pressure_pa=p, predicted_torque_nm=predicted,
            ratio=b.mean / predicted if predicted else None))
    return PredictionHistoryPublic(feeder_id=feeder_id, bucket_s=bucket_us / 1e6, points=points)


def _predicted_torque(session: Session, feeder_id: int, at_us: int,
                      pressure_pa: float | None) -> float | None:
    if pressure_pa is None:
        return None
    try:
        unit, _, _ = unit_for(session, feeder_id, at_us)
    except MissingInputError:
        return None
    return unit.torque.total_nm * max(pressure_pa, 0.0)
