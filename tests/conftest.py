"""Shared fixtures: scene builders and Hypothesis strategies for the model tests; databases on
both engines, the app and API keys for the service tests."""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import hypothesis
import psycopg
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, reject
from hypothesis import strategies as st
from sqlalchemy import text

from model import Feedstock, Geometry, ModelInputError, Node, Scene
from service.api.app import create_app
from service.auth import create_key
from service.db import make_engine, session_factory, upgrade
from service.runtime import build_runtime
from service.settings import Settings

LOOPBACK_RECEIVERS = "127.0.0.1"
"""PLUGWATCH_WEBHOOK_ALLOW_PRIVATE for the tests' receivers (tests/receiver.py)"""

hypothesis.settings.register_profile("ci", deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.filter_too_much])
hypothesis.settings.load_profile("ci")


def straight_geometry(case_m: float = 0.0381, shaft_m: float = 0.0159, plug_m: float = 0.17,
                      pitch_m: float = 0.0508) -> Geometry:
    """Constant annulus everywhere: hopper 0-0.15 m, flights to 0.33 m, then the plug."""
    return Geometry((Node(0.0, case_m, shaft_m), Node(0.33 + plug_m, case_m, shaft_m)),
                    hopper_end_m=0.15, flight_end_m=0.33, pitch_m=pitch_m,
                    flight_thickness_m=0.0064)


def converging_plug_geometry(alpha_deg: float, taper_m: float = 0.04,
                             outlet_case_m: float = 0.0245, shaft_m: float = 0.0159,
                             straight_m: float = 0.13) -> Geometry:
    """Flights to 0.33 m, then a plug converging at half-angle α over ``taper_m``, then straight."""
    entry_case_m = outlet_case_m + taper_m * math.tan(math.radians(alpha_deg))
    return Geometry((Node(0.0, entry_case_m, shaft_m), Node(0.33, entry_case_m, shaft_m),
                     Node(0.33 + taper_m, outlet_case_m, shaft_m),
                     Node(0.33 + taper_m + straight_m, outlet_case_m, shaft_m)),
                    hopper_end_m=0.15, flight_end_m=0.33, pitch_m=0.0508,
                    flight_thickness_m=0.0064)


def variable_pitch_geometry() -> Geometry:
    """Tapered shaft and case in the flights, converging then straight plug, pitch per node."""
    return Geometry((Node(0.0, 0.04, 0.015), Node(0.1, 0.04, 0.015), Node(0.3, 0.035, 0.017),
                     Node(0.36, 0.03, 0.017), Node(0.42, 0.026, 0.017), Node(0.6, 0.026, 0.017)),
                    hopper_end_m=0.1, flight_end_m=0.36,
                    pitch_m=(0.06, 0.06, 0.05, 0.04, 0.04, 0.04), flight_thickness_m=0.005)


def scene(geometry: Geometry, phi_w: float = 21.8, phi_i: float = 50.0,
          backpressure_pa: float = 273e3, **kwargs: object) -> Scene:
    return Scene(geometry, Feedstock(phi_w, phi_i), backpressure_pa, **kwargs)  # type: ignore[arg-type]


@st.composite
def geometries(draw: st.DrawFn) -> Geometry:
    """Valid geometries across the model's domain (gentle to steep tapers, variable pitch)."""
    count = draw(st.integers(2, 6))
    x = [0.0]
    for _ in range(count - 1):
        x.append(x[-1] + draw(st.floats(0.02, 0.3)))
    case = [draw(st.floats(0.015, 0.08)) for _ in range(count)]
    for i in range(1, count):  # keep every taper below 45°
        dx = x[i] - x[i - 1]
        case[i] = min(max(case[i], case[i - 1] - 0.9 * dx), case[i - 1] + 0.9 * dx)
    shaft_fraction = draw(st.floats(0.0, 0.7))
    nodes = tuple(Node(xi, ci, min(case) * shaft_fraction) for xi, ci in zip(x, case, strict=True))
    hopper = draw(st.floats(0.0, 0.4)) * x[-1]
    flight = hopper + draw(st.floats(0.2, 1.0)) * (x[-1] - hopper)
    pitch: float | tuple[float, ...] = draw(
        st.floats(0.03, 0.1) | st.tuples(*[st.floats(0.03, 0.1)] * count))
    try:
        return Geometry(nodes, hopper, flight, pitch, draw(st.floats(0.0, 0.008)))
    except ModelInputError:
        reject()


feedstocks = st.builds(
    Feedstock,
    wall_friction_angle_deg=st.floats(5.0, 40.0),
    internal_friction_angle_deg=st.floats(25.0, 70.0),
    walker_case=st.floats(0.6, 1.4),
    walker_shaft=st.floats(0.6, 1.4),
)
backpressures = st.floats(1e3, 2e6)


# ------------------------------------------------------------------ storage and service

PG_ADMIN_DSN = "host=127.0.0.1 port=5432 user=postgres dbname=test"


def _pg_admin() -> psycopg.Connection:
    try:
        return psycopg.connect(PG_ADMIN_DSN, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError as error:
        pytest.fail(f"PostgreSQL is unreachable at 127.0.0.1:5432 ({error}); "
                    "run scripts/ensure-postgres.sh — storage tests never skip", pytrace=False)


@pytest.fixture(scope="session")
def postgresql_url() -> Iterator[str]:
    """A fresh PostgreSQL database for this test session, dropped afterwards."""
    name = f"plugwatch_test_{uuid.uuid4().hex[:12]}"
    with _pg_admin() as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    yield f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    with _pg_admin() as admin:
        admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def sqlite_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    return f"sqlite:///{tmp_path_factory.mktemp('sqlite') / 'plugwatch.db'}"


@pytest.fixture(scope="session", params=["sqlite", "postgresql"])
def migrated_url(request: pytest.FixtureRequest) -> str:
    """A database URL on each engine, migrated to head once per session."""
    url: str = request.getfixturevalue(f"{request.param}_url")
    upgrade(url)
    return url


TABLES = ("web_sessions", "delivery_attempts", "outbox", "webhook_subscriptions", "rule_state",
          "alarm_journal", "alarms", "calibrations", "readings", "feedstock_assignments", "feeders",
          "feedstocks", "api_keys", "readings_5s", "readings_10s", "readings_1m", "readings_10m",
          "readings_1h")
"""Emptied after each test (the rollup tables have no key to ``feeders`` to cascade from)"""


@pytest.fixture
def db_url(migrated_url: str) -> Iterator[str]:
    """The migrated database, emptied after each test."""
    yield migrated_url
    engine = make_engine(migrated_url)
    with engine.begin() as conn:
        if engine.dialect.name == "postgresql":
            conn.execute(text(f"TRUNCATE {', '.join(TABLES)} RESTART IDENTITY CASCADE"))
        else:
            for table in TABLES:
                conn.execute(text(f"DELETE FROM {table}"))
    engine.dispose()


@pytest.fixture
def settings(db_url: str, tmp_path: Path) -> Settings:
    # the tests' webhook receivers listen on 127.0.0.1: allowed here, explicitly, never by default
    return Settings(database_url=db_url, data_dir=tmp_path, max_body_bytes=4 * 1024 * 1024,
                    webhook_allow_private=LOOPBACK_RECEIVERS)


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    runtime = build_runtime(settings)
    with TestClient(create_app(runtime)) as test_client:
        yield test_client
    runtime.close()


def make_key(settings: Settings, *scopes: str) -> dict[str, str]:
    """Authorization headers for a fresh key with ``scopes``."""
    engine = make_engine(settings.resolved_database_url)
    with session_factory(engine)() as session:
        key = create_key(session, "test", scopes, settings.secret_key)
        session.commit()
    engine.dispose()
    return {"Authorization": f"Bearer {key}"}


@pytest.fixture
def admin(settings: Settings) -> dict[str, str]:
    return make_key(settings, "admin")


@pytest.fixture
def reader(settings: Settings) -> dict[str, str]:
    return make_key(settings, "read")


@pytest.fixture
def ingester(settings: Settings) -> dict[str, str]:
    return make_key(settings, "ingest")


@pytest.fixture
def operator(settings: Settings) -> dict[str, str]:
    return make_key(settings, "operate")


DEMO_GEOMETRY_JSON: dict[str, Any] = {
    "nodes": [{"x_m": 0.0, "case_radius_m": 0.0381, "shaft_radius_m": 0.0159},
              {"x_m": 0.25, "case_radius_m": 0.0381, "shaft_radius_m": 0.0159},
              {"x_m": 0.33, "case_radius_m": 0.0245, "shaft_radius_m": 0.0159},
              {"x_m": 0.5, "case_radius_m": 0.0245, "shaft_radius_m": 0.0159}],
    "hopper_end_m": 0.15, "flight_end_m": 0.33, "pitch_m": 0.0508, "flight_thickness_m": 0.0064,
}
DRIVE_JSON = {"motor_rated_torque_nm": 95.0, "gear_ratio": 25.0, "drive_efficiency": 0.92,
              "rated_screw_speed_rad_s": 6.0}
FEEDSTOCK_JSON = {"name": "corn stover", "wall_friction_angle_deg": 21.8,
                  "internal_friction_angle_deg": 50.0, "source": "DEM"}


@pytest.fixture
def feeder(client: TestClient, admin: dict[str, str]) -> dict[str, Any]:
    """A feeder with a feedstock, created through the API."""
    fs = client.post("/v1/feedstocks", json=FEEDSTOCK_JSON, headers=admin)
    assert fs.status_code == 201, fs.text
    body = {"name": "feeder A", "geometry": DEMO_GEOMETRY_JSON, "drive": DRIVE_JSON,
            "feedstock_id": fs.json()["id"], "max_plug_pressure_pa": 5e6}
    made = client.post("/v1/feeders", json=body, headers=admin)
    assert made.status_code == 201, made.text
    result: dict[str, Any] = made.json()
    return result


@pytest.fixture
def calibrated(client: TestClient, admin: dict[str, str], ingester: dict[str, str],
               feeder: dict[str, Any]) -> dict[str, Any]:
    """The feeder after 10 healthy minutes and a calibration over them."""
    from alarm_fixtures import healthy, iso, post

    fid = int(feeder["id"])
    post(client, ingester, fid, healthy(0, 600))
    r = client.post(f"/v1/feeders/{fid}/calibration", headers=admin,
                    json={"start": iso(0), "end": iso(600)})
    assert r.status_code == 201, r.text
    return {**feeder, "calibration": r.json()}
