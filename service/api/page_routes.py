"""The routes the control-room page reads through: the plant overview in one call, a feeder's
trend in one call, and the live event stream (docs/architecture.md).

Each handler translates HTTP to one domain call (:mod:`service.overview`,
:mod:`service.trend`, :mod:`service.events`).
"""

from __future__ import annotations

from fastapi import APIRouter

from core.clock import now_us
from service.api.deps import ReadScope, SessionDep
from service.overview import overview
from service.schemas import OverviewPublic

router = APIRouter(prefix="/v1", dependencies=[ReadScope])


@router.get("/overview", tags=["page"])
def plant_overview(session: SessionDep) -> OverviewPublic:
    """Every feeder at a glance: latest torque, reactor pressure and screw speed with their
    ages, the calibrated expected torque and band in force, torque-inferred plug pressure
    against its limit, the absolute torque limits, staleness, and the annunciated alarms
    (counts by priority, the worst one)."""
    return overview(session, now_us())
