"""Storage on both engines: migrations up, down and up again; SQLite pragmas; schema checks."""

from __future__ import annotations

import pytest
from sqlalchemy import inspect, text

from service.db import (
    SchemaNotAtHeadError,
    check_schema,
    current_revision,
    downgrade,
    head_revision,
    make_engine,
    upgrade,
)

TABLES = {"feedstocks", "feeders", "feedstock_assignments", "readings", "api_keys",
          "calibrations", "alarms", "alarm_journal", "rule_state", "webhook_subscriptions",
          "outbox", "delivery_attempts", "readings_1s", "readings_10s", "readings_1m",
          "readings_10m", "readings_1h", "history_horizons"}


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
