"""Storage on both engines: migrations up, down and up again; SQLite pragmas; schema checks."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import inspect, text

from service.api.app import create_app
from service.db import (
    SchemaNotAtHeadError,
    check_schema,
    current_revision,
    downgrade,
    head_revision,
    make_engine,
    upgrade,
)
from service.runtime import build_runtime
from service.settings import Settings

TABLES = {"feedstocks", "feeders", "feedstock_assignments", "readings", "api_keys",
          "calibrations", "alarms", "alarm_journal", "rule_state", "webhook_subscriptions",
          "outbox", "delivery_attempts", "readings_1s", "readings_10s", "readings_1m",
          "readings_10m", "readings_1h", "history_horizons", "web_sessions"}


@pytest.fixture(params=["sqlite", "postgresql"])
def empty_url(request: pytest.FixtureRequest, tmp_path: object) -> str:
    """An unmigrated database on each engine (a separate one from the session's)."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path}/fresh.db"
    import uuid

    from conftest import _pg_admin

    name = f"plugwatch_mig_{uuid.uuid4().hex[:10]}"
    with _pg_admin() as admin:
        admin.execute(f'CREATE DATABASE "{name}"')

    def drop() -> None:
        with _pg_admin() as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    request.addfinalizer(drop)
    return f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"


def table_names(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names()) - {"alembic_version"}
    finally:
        engine.dispose()


def test_upgrade_downgrade_upgrade(empty_url: str) -> None:
    assert table_names(empty_url) == set()
    upgrade(empty_url)
    assert table_names(empty_url) == TABLES
    downgrade(empty_url)
    assert table_names(empty_url) == set()
    upgrade(empty_url)
    engine = make_engine(empty_url)
    assert current_revision(engine) == head_revision(empty_url)
    check_schema(engine)
    engine.dispose()


def test_schema_behind_head_is_refused_with_the_fix(empty_url: str) -> None:
    engine = make_engine(empty_url)
    with pytest.raises(SchemaNotAtHeadError, match="run `plugwatch db upgrade`"):
        check_schema(engine)
    engine.dispose()


def test_readings_primary_key_is_the_time_series_index(db_url: str) -> None:
    engine = make_engine(db_url)
    pk = inspect(engine).get_pk_constraint("readings")
    assert pk["constrained_columns"] == ["feeder_id", "channel", "ts_us"]
    engine.dispose()


def test_sqlite_runs_wal_with_foreign_keys(tmp_path: object) -> None:
    url = f"sqlite:///{tmp_path}/pragmas.db"
    engine = make_engine(url, busy_timeout_s=7.5)
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert conn.execute(text("PRAGMA busy_timeout")).scalar() == 7500
    engine.dispose()


@pytest.mark.parametrize(("level", "code"), [("FULL", 2), ("NORMAL", 1), ("EXTRA", 3)])
def test_sqlite_synchronous_follows_the_setting(tmp_path: object, level: str, code: int) -> None:
    engine = make_engine(f"sqlite:///{tmp_path}/sync.db", synchronous=level)
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA synchronous")).scalar() == code
    engine.dispose()


def test_the_runtime_applies_the_synchronous_setting_full_by_default(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path}/runtime.db"
    upgrade(url)
    for settings, code in ((Settings(database_url=url), 2),
                           (Settings(database_url=url, sqlite_synchronous="NORMAL"), 1)):
        runtime = build_runtime(settings)
        with runtime.engine.connect() as conn:
            assert conn.execute(text("PRAGMA synchronous")).scalar() == code
        runtime.close()


def test_readyz_tells_an_anonymous_caller_nothing_of_the_database(tmp_path: Path) -> None:
    """A database that does not answer: 503, and the driver's error (host, port, user) stays
    in the service log."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    url = f"postgresql+psycopg://secretuser@127.0.0.1:{port}/plantdb?connect_timeout=2"
    runtime = build_runtime(Settings(database_url=url, data_dir=tmp_path), require_schema=False)
    with TestClient(create_app(runtime)) as client:
        r = client.get("/readyz")
    runtime.close()
    assert r.status_code == 503
    assert r.json() == {"status": "not ready",
                        "reason": "database unreachable (see the service log)"}
