"""The demo feeder the service seeds for ``plugwatch serve --demo``: the model's demo geometry
and feedstock on the demo drive, auto-calibrated from its first two minutes."""

from __future__ import annotations

from sqlalchemy import select

from core.drive import DEMO_DRIVE
from model import demo_feedstock, demo_geometry
from model.scene_io import GeometryIn
from service.auth import create_key
from service.feeders import create_feeder, create_feedstock
from service.runtime import Runtime
from service.schemas import DriveIn, FeederCreate, FeedstockCreate
from service.tables import FeederRow

DEMO_FEEDER = "demo feeder"
"""The demo feeder's name"""
DEMO_MAX_PLUG_PRESSURE_PA = 5e6
"""The demo feeder's plug pressure limit [Pa]"""
DEMO_AUTO_CALIBRATE_S = 120
"""The demo feeder calibrates itself from its first two minutes of torque [s]"""


def demo_geometry_in() -> GeometryIn:
    """The model's demo geometry as the API takes it."""
    g = demo_geometry()
    return GeometryIn.model_validate({
        "nodes": [{"x_m": n.x_m, "case_radius_m": n.case_radius_m,
                   "shaft_radius_m": n.shaft_radius_m} for n in g.nodes],
        "hopper_end_m": g.hopper_end_m, "flight_end_m": g.flight_end_m, "pitch_m": g.pitch_m,
        "flight_thickness_m": g.flight_thickness_m})


def seed_demo(runtime: Runtime) -> str:
    """Create the demo feedstock and feeder if absent; return a fresh admin key."""
    with runtime.sessions() as session:
        if session.scalars(select(FeederRow).where(FeederRow.name == DEMO_FEEDER)).first() is None:
            fs = demo_feedstock()
            feedstock = create_feedstock(session, FeedstockCreate(
                name=fs.name, wall_friction_angle_deg=fs.wall_friction_angle_deg,
                internal_friction_angle_deg=fs.internal_friction_angle_deg,
                source="thesis DEM: μ_pb 0.4 (Eq. 81), μ_pp 0.5 (Fig. 6.5)"))
            create_feeder(session, FeederCreate(
                name=DEMO_FEEDER, geometry=demo_geometry_in(), drive=DriveIn.of(DEMO_DRIVE),
                feedstock_id=feedstock.id, max_plug_pressure_pa=DEMO_MAX_PLUG_PRESSURE_PA,
                bands={"auto_calibrate_s": DEMO_AUTO_CALIBRATE_S}))
        key = create_key(session, "demo", ["admin"], runtime.settings.secret_key)
        session.commit()
    return key
