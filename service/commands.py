"""The service's CLI commands: serve, db, keys (kept apart from the model CLI's imports)."""

from __future__ import annotations

import argparse
import gc
import threading
from collections.abc import Callable

from pydantic import ValidationError
from sqlalchemy import select

from model import demo_feedstock, demo_geometry
from model.scene_io import GeometryIn
from service.api.schemas import Drive, FeederCreate, FeedstockCreate
from service.auth import create_key
from service.cli import ServiceCliError
from service.db import (
    SchemaNotAtHeadError,
    current_revision,
    downgrade,
    make_engine,
    session_factory,
    upgrade,
)
from service.feeders import create_feeder, create_feedstock
from service.settings import Settings, get_settings
from service.tables import FeederRow

DEMO_FEEDER = "demo feeder"
DEMO_DRIVE = Drive(motor_rated_torque_nm=95.0, gear_ratio=25.0, drive_efficiency=0.92,
                   rated_screw_speed_rad_s=6.0)
"""A 15 kW, 1500 rpm motor through a 25:1 gearbox: 2185 N·m rated at the screw [N·m]"""


def load_settings() -> Settings:
    try:
        return get_settings()
    except ValidationError as error:
        detail = error.errors()[0]
        field = ".".join(str(p) for p in detail["loc"]) or "settings"
        raise ServiceCliError(f"settings: {field}: {detail['msg']}") from None


def run(args: argparse.Namespace) -> int:
    settings = load_settings()
    url = settings.resolved_database_url
    if args.command == "db":
        if args.action == "upgrade":
            upgrade(url, args.revision or "head")
        elif args.action == "downgrade":
            downgrade(url, args.revision or "base")
        print(f"database schema at {current_revision(make_engine(url)) or 'base'} ({_safe(url)})")
        return 0
    if args.command == "dispatch":
        return dispatch(settings)
    if args.command == "keys":
        with session_factory(make_engine(url))() as session:
            key = create_key(session, args.name, args.scope, settings.secret_key)
            session.commit()
        print(key)
        return 0
    return serve(settings, args)


def _safe(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def seed_demo(settings: Settings) -> str:
    """Create the demo feedstock and feeder if absent; return a fresh admin key."""
    engine = make_engine(settings.resolved_database_url)
    with session_factory(engine)() as session:
        if session.scalars(select(FeederRow).where(FeederRow.name == DEMO_FEEDER)).first() is None:
            fs = demo_feedstock()
            feedstock = create_feedstock(session, FeedstockCreate(
                name=fs.name, wall_friction_angle_deg=fs.wall_friction_angle_deg,
                internal_friction_angle_deg=fs.internal_friction_angle_deg,
                source="thesis DEM: μ_pb 0.4 (Eq. 81), μ_pp 0.5 (Fig. 6.5)"))
            g = demo_geometry()
            geometry = GeometryIn(nodes=[{"x_m": n.x_m, "case_radius_m": n.case_radius_m,
                                          "shaft_radius_m": n.shaft_radius_m} for n in g.nodes],
                                  hopper_end_m=g.hopper_end_m, flight_end_m=g.flight_end_m,
                                  pitch_m=g.pitch_m, flight_thickness_m=g.flight_thickness_m)
            create_feeder(session, FeederCreate(name=DEMO_FEEDER, geometry=geometry,
                                                drive=DEMO_DRIVE, feedstock_id=feedstock.id,
                                                max_plug_pressure_pa=5e6,
                                                bands={"auto_calibrate_s": 120}))
        key = create_key(session, "demo", ["admin"], settings.secret_key)
        session.commit()
    engine.dispose()
    return key


def serve(settings: Settings, args: argparse.Namespace) -> int:
    import uvicorn

    from service.api.app import create_app
    from service.background import Background, feeder_adapters

    host, port = args.host or settings.host, args.port or settings.port
    try:
        app = create_app(settings)
    except SchemaNotAtHeadError as error:
        raise ServiceCliError(str(error)) from None
    if args.demo:
        key = seed_demo(settings)
        print(f"PlugWatch on http://{host}:{port}  (API docs: http://{host}:{port}/docs)")
        print(f"admin API key (shown once): {key}")
        print(f"try: curl -H 'Authorization: Bearer {key}' http://{host}:{port}/v1/feeders")
    background = Background(make_engine(settings.resolved_database_url), settings)
    extra = [demo_simulator(app.state.plugwatch.pipeline, args.simulate)] \
        if args.demo and args.simulate != "none" else []
    extra += [adapter.run for adapter in feeder_adapters(app.state.plugwatch)]
    background.start(extra)
    gc.collect()
    gc.freeze()  # long-lived start-up objects out of the collector: shorter ingest pauses
    try:
        uvicorn.run(app, host=host, port=port, log_level="info")
    finally:
        background.stop()
    return 0


DEMO_SEGMENT_S = 3600.0
"""The demo simulator runs its scenario in one-hour segments, one after another [s]"""


def demo_simulator(pipeline: object, scenario: str) -> Callable[[threading.Event], object]:
    """The simulated plant feeding the demo feeder in-process, in real time, until stopped."""
    from adapters.simulator import PlantConfig, SimulatorAdapter, scenario_named
    from adapters.sinks import PipelineSink

    scenario_named(scenario)  # a bad name fails now, with the known names
    sink = PipelineSink(pipeline)

    def run(stop: threading.Event) -> None:
        segment = 0
        while not stop.is_set():
            SimulatorAdapter(sink, config=PlantConfig(seed=segment), scenario=scenario,
                             duration_s=DEMO_SEGMENT_S, speed=1.0).run(stop)
            segment += 1

    print(f"simulated plant: scenario {scenario!r} feeding the demo feeder in real time")
    return run


def dispatch(settings: Settings) -> int:
    """A standalone webhook dispatcher until SIGTERM / SIGINT."""
    import signal

    from service.background import dispatch_config
    from service.webhooks.worker import run_dispatch

    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        run_dispatch(settings.resolved_database_url, dispatch_config(settings), stop)
    except SchemaNotAtHeadError as error:
        raise ServiceCliError(str(error)) from None
    return 0
