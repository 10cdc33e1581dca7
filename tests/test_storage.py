"""Storage on both engines: migrations up, down and up again; SQLite pragmas; schema checks."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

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
          "outbox", "delivery_attempts", "readings_5s", "readings_10s", "readings_1m",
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


def test_migration_0008_turns_the_1_s_level_into_5_s_rows_and_back(empty_url: str,
                                                                   tmp_path: Path) -> None:
    """Readings stored at head; down to 0007 the 1 s level is rebuilt from them, up again
    the 5 s level from the 1 s rows; each time equal to a GROUP BY of the raw rows (min, max,
    count exactly, the sum to the rounding of 10 values added in another order), and the
    retention horizons follow (the 1 s one the later of 5 s and raw)."""
    from core.clock import from_us
    from core.reading import Reading
    from service.demo import seed_demo

    upgrade(empty_url)
    runtime = build_runtime(Settings(database_url=empty_url, data_dir=tmp_path), alarms=False)
    seed_demo(runtime)
    start = 1_767_225_600_000_000  # 2026-01-01T00:00Z
    runtime.pipeline.ingest([Reading(1, from_us(start + i * 370_000), "screw_torque_nm",
                                     100.0 + (i * 37) % 11 / 3, "can") for i in range(400)]
                            + [Reading(1, from_us(start + 2 * 86_400_000_000 + i * 1_000_000),
                                       "reactor_pressure_pa", 2e5 + i, "can")  # 2 days on
                               for i in range(20)])
    runtime.close()
    engine = make_engine(empty_url)

    def rows(table: str) -> list[tuple[Any, ...]]:
        with engine.connect() as conn:
            return [tuple(r) for r in conn.execute(text(
                f"SELECT feeder_id, channel, bucket_us, min_value, max_value, sum_value, "
                f"value_count FROM {table} ORDER BY 1, 2, 3"))]

    def raw(width_us: int) -> list[tuple[Any, ...]]:
        with engine.connect() as conn:
            return [tuple(r) for r in conn.execute(text(
                f"SELECT feeder_id, channel, ts_us / {width_us} * {width_us}, MIN(value), "
                f"MAX(value), SUM(value), COUNT(*) FROM readings GROUP BY 1, 2, 3 "
                f"ORDER BY 1, 2, 3"))]

    def same(found: list[tuple[Any, ...]], expected: list[tuple[Any, ...]]) -> None:
        assert [r[:5] + r[6:] for r in found] == [r[:5] + r[6:] for r in expected]
        assert all(abs(f[5] - e[5]) <= 64 * 2.0**-52 * abs(e[5])
                   for f, e in zip(found, expected, strict=True))

    def horizons() -> set[tuple[Any, ...]]:
        with engine.connect() as conn:
            return {tuple(r) for r in conn.execute(text(
                "SELECT level, kept_from_us FROM history_horizons"))}

    same(rows("readings_5s"), raw(5_000_000))
    assert len(rows("readings_5s")) == 30 + 4  # 400 readings 0.37 s apart: 148 s; 20 s
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO history_horizons (feeder_id, level, kept_from_us) VALUES "
                          "(1, 'raw', :raw), (1, '5s', :five)"),
                     {"raw": start - 86_400_000_000, "five": start - 2 * 86_400_000_000})
    engine.dispose()
    downgrade(empty_url, "0007")
    assert "readings_5s" not in table_names(empty_url)
    same(rows("readings_1s"), raw(1_000_000))
    assert horizons() == {("raw", start - 86_400_000_000), ("1s", start - 86_400_000_000)}
    with engine.begin() as conn:  # what 0007 kept: 1 s rows only (raw ones are not read)
        conn.execute(text("DELETE FROM readings WHERE ts_us >= :t"), {"t": start + 100_000_000})
        conn.execute(text("UPDATE history_horizons SET kept_from_us = :k WHERE level = '1s'"),
                     {"k": start - 3 * 86_400_000_000})
    one_s = rows("readings_1s")
    engine.dispose()
    upgrade(empty_url)
    assert "readings_1s" not in table_names(empty_url)
    assert len(rows("readings_5s")) == 34 and sum(r[6] for r in rows("readings_5s")) == 420
    five: dict[tuple[int, int, int], list[Any]] = {}
    for f, c, b, lo, hi, total, n in one_s:
        have = five.setdefault((f, c, b - b % 5_000_000), [lo, hi, 0.0, 0])
        have[0], have[1], have[2], have[3] = min(have[0], lo), max(have[1], hi), \
            have[2] + total, have[3] + n
    same(rows("readings_5s"), [(*k, *v) for k, v in sorted(five.items())])
    assert horizons() == {("raw", start - 86_400_000_000), ("5s", start - 3 * 86_400_000_000)}
    engine.dispose()


def test_migration_0009_drops_the_rollup_keys_and_keeps_every_row(empty_url: str,
                                                                   tmp_path: Path) -> None:
    """Up to 0009 the rollup rows stay as they were (SQLite rebuilds the tables: still
    ``WITHOUT ROWID``, keyed (feeder, channel, bucket)) and no longer need a feeder; down to
    0008 rows of feeders that are gone are deleted and the key is back; up again the merge
    function works."""
    from core.channels import BY_NAME
    from core.clock import from_us
    from core.reading import Reading
    from service.demo import seed_demo

    upgrade(empty_url)
    runtime = build_runtime(Settings(database_url=empty_url, data_dir=tmp_path), alarms=False)
    seed_demo(runtime)  # feeder 1
    runtime.close()
    downgrade(empty_url, "0008")
    engine = make_engine(empty_url)
    start = 1_767_225_600_000_000  # 2026-01-01T00:00Z
    torque = BY_NAME["screw_torque_nm"].code
    with engine.begin() as conn:  # what 0008's hook left: rows of feeder 1
        conn.execute(text("INSERT INTO readings_5s VALUES (1, :t, :b, 1.5, 2.5, 4.0, 2), "
                          "(1, :t, :c, 3.0, 3.0, 3.0, 1)"),
                     {"t": torque, "b": start, "c": start + 5_000_000})
    sqlite = engine.dialect.name == "sqlite"

    def rollup_rows() -> list[tuple[Any, ...]]:
        with engine.connect() as conn:
            return [tuple(r) for r in conn.execute(text(
                "SELECT * FROM readings_5s ORDER BY feeder_id, channel, bucket_us"))]

    def without_rowid() -> bool:
        with engine.connect() as conn:
            sql = conn.execute(text("SELECT sql FROM sqlite_master WHERE name = 'readings_5s'"
                                    )).scalar_one()
        return "WITHOUT ROWID" in sql.upper()

    kept = rollup_rows()
    engine.dispose()
    upgrade(empty_url, "0009")
    assert rollup_rows() == kept
    assert not inspect(engine).get_foreign_keys("readings_5s")
    assert inspect(engine).get_pk_constraint("readings_5s")["constrained_columns"] == [
        "feeder_id", "channel", "bucket_us"]
    if sqlite:
        assert without_rowid()
    with engine.begin() as conn:  # a feeder deleted by hand without its rollups
        conn.execute(text("INSERT INTO readings_5s VALUES (999, 0, :b, 1.0, 1.0, 1.0, 1)"),
                     {"b": start})
    engine.dispose()
    downgrade(empty_url, "0008")
    assert rollup_rows() == kept
    assert [k["referred_table"] for k in inspect(engine).get_foreign_keys("readings_5s")] == [
        "feeders"]
    if sqlite:
        assert without_rowid()
    engine.dispose()
    upgrade(empty_url)
    runtime = build_runtime(Settings(database_url=empty_url, data_dir=tmp_path), alarms=False)
    runtime.pipeline.ingest([Reading(1, from_us(start + 6_000_000), "screw_torque_nm", 0.5,
                                     "can")])
    runtime.close()
    assert rollup_rows()[1] == (1, torque, start + 5_000_000, 0.5, 3.0, 3.5, 2)  # merged
    engine.dispose()
