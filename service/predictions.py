"""The model evaluated for a feeder at a time: its feedstock then, the reactor pressure then.

The model is linear in the backpressure, so the service evaluates it once per (geometry,
feedstock, model variant) at 1 Pa and scales: a new reactor-pressure reading never recomputes
the model, and the same scene is never computed twice in a row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from sqlalchemy.orm import Session

from core.channels import BY_NAME
from core.clock import from_us
from model import Feedstock, Geometry, ModelResult, Scene, evaluate
from service.errors import MissingInputError
from service.feeders import (
    assignment_at,
    get_feeder,
    get_feedstock,
    model_feedstock,
    model_geometry,
)
from service.readings import latest_at

REACTOR = BY_NAME["reactor_pressure_pa"]


@lru_cache(maxsize=1024)
def unit_result(geometry: Geometry, feedstock: Feedstock, trailing_flight: bool) -> ModelResult:
    """The model at a backpressure of 1 Pa: every figure per pascal (cached by inputs)."""
    return evaluate(Scene(geometry, feedstock, 1.0, trailing_flight))


def scaled_result(unit: ModelResult, backpressure_pa: float) -> dict[str, Any]:
    """The model result at ``backpressure_pa`` [Pa] from the per-pascal one (exact: linear)."""
    sigma = max(backpressure_pa, 0.0)
    t = unit.torque.scaled(sigma)
    profile = unit.profile
    return {
        "backpressure_pa": sigma,
        "peak_pressure_pa": unit.peak_pressure_pa * sigma,
        "peak_x_m": unit.peak_x_m,
        "flight_end_pressure_pa": unit.flight_end_pressure_pa * sigma,
        "torque_nm": {"plug": t.plug_nm, "screw": t.screw_nm, "total": t.total_nm},
        "torque_breakdown_nm": t.as_dict(),
        "torque_nm_per_pa": unit.torque.total_nm,
        "peak_pressure_ratio": unit.peak_pressure_pa,
        "profile": {"x_m": profile.x_m.tolist(),
                    "pressure_pa": (profile.pressure_pa * sigma).tolist(),
                    "torque_per_length_nm_per_m":
                        (profile.torque_per_length_nm_per_m * sigma).tolist(),
                    "section": list(profile.section)},
        "warnings": [w.as_dict() for w in unit.warnings],
    }


@dataclass(frozen=True)
class Prediction:
    feeder_id: int
    at_us: int
    feedstock_id: int
    feedstock_name: str
    reactor_pressure_pa: float
    reactor_pressure_us: int
    unit: ModelResult

    @property
    def torque_nm(self) -> float:
        return self.unit.torque.total_nm * max(self.reactor_pressure_pa, 0.0)

    def as_dict(self) -> dict[str, Any]:
        return {"feeder_id": self.feeder_id, "at": from_us(self.at_us).isoformat(),
                "feedstock": {"id": self.feedstock_id, "name": self.feedstock_name},
                "reactor_pressure_pa": self.reactor_pressure_pa,
                "reactor_pressure_time": from_us(self.reactor_pressure_us).isoformat(),
                "result": scaled_result(self.unit, self.reactor_pressure_pa)}


def unit_for(session: Session, feeder_id: int, at_us: int) -> tuple[ModelResult, int, str]:
    """The per-pascal model result for the feeder's feedstock at ``at_us``."""
    feeder = get_feeder(session, feeder_id)
    assignment = assignment_at(session, feeder_id, at_us)
    if assignment is None:
        raise MissingInputError(f"feeder {feeder_id} has no feedstock at "
                                f"{from_us(at_us).isoformat()}: assign one with POST "
                                f"/v1/feeders/{feeder_id}/feedstock")
    feedstock = get_feedstock(session, assignment.feedstock_id)
    unit = unit_result(model_geometry(feeder), model_feedstock(feedstock), feeder.trailing_flight)
    return unit, feedstock.id, feedstock.name


def predict(session: Session, feeder_id: int, at_us: int) -> Prediction:
    """The model for a feeder at ``at_us``: raises :class:`MissingInputError` naming what is
    missing (a feedstock, or a reactor_pressure_pa reading at or before that time)."""
    unit, feedstock_id, name = unit_for(session, feeder_id, at_us)
    pressure = latest_at(session.connection(), feeder_id, REACTOR.code, at_us)
    if pressure is None:
        raise MissingInputError(f"feeder {feeder_id} has no reactor_pressure_pa reading at or "
                                f"before {from_us(at_us).isoformat()}: post one to /v1/readings")
    if not math.isfinite(unit.torque.total_nm * max(pressure.value, 0.0)):
        raise MissingInputError("prediction overflows; check the feedstock")
    return Prediction(feeder_id, at_us, feedstock_id, name, pressure.value, pressure.ts_us, unit)
