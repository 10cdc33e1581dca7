"""Export (HTTP and CLI) streams exact CSV in constant memory; db backup copies a live SQLite
database; db prune shows and applies retention."""

from __future__ import annotations

import csv
import io
import sqlite3
import threading
import tracemalloc
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from cli import main
from core.clock import iso_z, to_us
from history_fixtures import (
    BASE_US,
    HOUR_US,
    history,  # noqa: F401 - the fixture
    ingest,
)
from service.history.export import export_csv, unit
from service.history.levels import DAY_US
from service.history.planner import origin_of
from service.readings import bucketed
from service.runtime import Runtime

START, END = iso_z(BASE_US), iso_z(BASE_US + HOUR_US)


def rows_of(body: bytes) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(body.decode())))


def test_raw_export_is_exact_time_ordered_and_names_units(
        history: tuple[Runtime, int]) -> None:  # noqa: F811
    runtime, fid = history
    ingest(runtime, fid, [(BASE_US + 2, "screw_torque_nm", 0.1 + 0.2),
                          (BASE_US + 1, "reactor_pressure_pa", 273_000.5),
                          (BASE_US + 3, "motor_torque_pct", 40.0)])
    body = b"".join(export_csv(runtime.engine, fid, [1, 2, 3], BASE_US, BASE_US + HOUR_US, None))
    assert body.splitlines()[0] == b"time,channel,unit,value,source"
    got = [(r["time"], r["channel"], r["unit"], float(r["value"]), r["source"])
           for r in rows_of(body)]
    screw = next(r[3] for r in got if r[4] == "drive")
    assert got == [
        ("2026-01-01T00:00:00.000001Z", "reactor_pressure_pa", "Pa", 273_000.5, "can"),
        ("2026-01-01T00:00:00.000002Z", "screw_torque_nm", "N·m", 0.1 + 0.2, "can"),
        ("2026-01-01T00:00:00.000003Z", "screw_torque_nm", "N·m", screw, "drive"),
        ("2026-01-01T00:00:00.000003Z", "motor_torque_pct", "%", 40.0, "can")]
    assert unit(4) == "rad/s"


@pytest.mark.parametrize("align", ["start", "epoch"])
def test_bucketed_export_equals_the_bucketed_query(history: tuple[Runtime, int],  # noqa: F811
                                                   align: str) -> None:
    runtime, fid = history
    ingest(runtime, fid, [(BASE_US + i * 700_000, "screw_torque_nm", float(i % 13))
                          for i in range(6000)])
    window = (BASE_US + 5, BASE_US + 4200_000_000, 2_000_000)
    body = b"".join(export_csv(runtime.engine, fid, [1], *window, align=align))
    with runtime.engine.connect() as conn:
        expected = bucketed(conn, fid, 1, *window, origin_of(window[0], window[2], align))
    assert [b.start_us % window[2] for b in expected[:2]] == (
        [5, 5] if align == "start" else [0, 0])
    got = rows_of(body)
    assert len(got) == len(expected) > 2000  # more than one page of buckets
    for row, b in zip(got, expected, strict=True):
        assert to_us(datetime.fromisoformat(row["start"])) == b.start_us
        assert row["unit"] == "N·m"
        assert (float(row["min"]), float(row["max"]), float(row["mean"]), int(row["count"])) \
            == (b.min, b.max, b.mean, b.count)


def test_a_long_export_streams_in_bounded_memory(history: tuple[Runtime, int]) -> None:  # noqa: F811
    """200,000 readings (≈ 12 MB of CSV) pass through less than 4 MB of Python memory."""
    runtime, fid = history
    ingest(runtime, fid, [(BASE_US + i * 100_000, "screw_torque_nm", i / 7.0)
                          for i in range(200_000)])
    tracemalloc.start()
    size = rows = 0
    for chunk in export_csv(runtime.engine, fid, [1], BASE_US, BASE_US + DAY_US, None):
        size += len(chunk)
        rows += chunk.count(b"\n")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert rows == 200_001 and size > 10_000_000
    assert peak < 4_000_000, f"peak {peak:,} B for {size:,} B of CSV"


def test_export_endpoint_streams_csv_and_names_bad_input(
        client: TestClient, reader: dict[str, str], ingester: dict[str, str],
        feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    body = {"readings": [{"feeder_id": fid, "time": iso_z(BASE_US + i * 1_000_000),
                          "channel": "screw_torque_nm", "value": 100.0 + i} for i in range(90)]}
    assert client.post("/v1/readings", json=body, headers=ingester).status_code == 200
    url = f"/v1/feeders/{fid}/readings/export"
    r = client.get(url, params={"start": START, "end": END, "channel": "screw_torque_nm",
                                "bucket": "1m"}, headers=reader)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert [(x["start"], x["count"], x["max"]) for x in rows_of(r.content)] == [
        ("2026-01-01T00:00:00.000000Z", "60", "159.0"),
        ("2026-01-01T00:01:00.000000Z", "30", "189.0")]
    epoch = client.get(url, params={"start": iso_z(BASE_US + 30_000_000), "end": END,
                                    "channel": "screw_torque_nm", "bucket": "1m",
                                    "align": "epoch"}, headers=reader)
    assert [(x["start"], x["count"], x["min"]) for x in rows_of(epoch.content)] == [
        ("2026-01-01T00:00:00.000000Z", "30", "130.0"),
        ("2026-01-01T00:01:00.000000Z", "30", "160.0")]
    ignored = client.get(url, params={"start": START, "end": END, "align": "epoch"},
                         headers=reader)
    assert ignored.status_code == 422 and ignored.json()["detail"][0]["field"] == "query.align"
    raw = client.get(url, params={"start": START, "end": END}, headers=reader)
    assert len(rows_of(raw.content)) == 90
    bad = client.get(url, params={"channel": "torque"}, headers=reader)
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "query.channel[0]"
    bad = client.get(url, params={"format": "xlsx"}, headers=reader)
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "query.format"
    assert client.get(f"/v1/feeders/{fid + 1}/readings/export", headers=reader).status_code == 404
    assert client.get(url).status_code == 401


def cli(monkeypatch: pytest.MonkeyPatch, url: str, tmp_path: Path, *argv: str) -> int:
    from service.settings import get_settings  # the cached settings read the patched variables

    monkeypatch.setenv("PLUGWATCH_DATABASE_URL", url)
    monkeypatch.setenv("PLUGWATCH_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    try:
        return main(list(argv))
    finally:
        get_settings.cache_clear()


def test_cli_export_prune_and_backup(history: tuple[Runtime, int], db_url: str,  # noqa: F811
                                     tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    runtime, fid = history
    ingest(runtime, fid, [(BASE_US + i * 60_000_000, "screw_torque_nm", 1.0) for i in range(4320)])
    out = tmp_path / "torque.csv"
    assert cli(monkeypatch, db_url, tmp_path, "export", "--feeder-id", str(fid), "--start",
               iso_z(BASE_US), "--end", iso_z(BASE_US + 3 * DAY_US), "--bucket", "1d",
               "-o", str(out)) == 0
    assert [r["count"] for r in rows_of(out.read_bytes())] == ["1440"] * 3
    assert cli(monkeypatch, db_url, tmp_path, "export", "--feeder-id", str(fid), "--start",
               iso_z(BASE_US + 12 * HOUR_US), "--end", iso_z(BASE_US + 3 * DAY_US),
               "--bucket", "1d", "--align", "epoch", "-o", str(out)) == 0
    assert [(r["start"], r["count"]) for r in rows_of(out.read_bytes())] == [
        ("2026-01-01T00:00:00.000000Z", "720"), ("2026-01-02T00:00:00.000000Z", "1440"),
        ("2026-01-03T00:00:00.000000Z", "1440")]
    assert cli(monkeypatch, db_url, tmp_path, "export", "--feeder-id", str(fid), "--align",
               "epoch") == 2
    assert "--align: applies to buckets only" in capsys.readouterr().err
    assert cli(monkeypatch, db_url, tmp_path, "export", "--feeder-id", str(fid), "--channel",
               "speed") == 2
    assert "--channel[0]: unknown channel 'speed'" in capsys.readouterr().err
    monkeypatch.setenv("PLUGWATCH_RETENTION_RAW_DAYS", "1")
    assert cli(monkeypatch, db_url, tmp_path, "db", "prune", "--dry-run") == 0
    shown = capsys.readouterr().out
    assert " raw: before " in shown and "would delete" in shown
    with runtime.engine.connect() as conn:
        assert conn.execute(text("SELECT COUNT(*) FROM readings WHERE feeder_id = :f"),
                            {"f": fid}).scalar_one() == 4320
    backup = tmp_path / "copy.db"
    code = cli(monkeypatch, db_url, tmp_path, "db", "backup", str(backup))
    if runtime.engine.dialect.name == "postgresql":
        assert code == 2 and "pg_dump" in capsys.readouterr().err
        return
    assert code == 0 and backup.is_file()
    assert cli(monkeypatch, db_url, tmp_path, "db", "backup", str(backup)) == 2
    assert "already exists" in capsys.readouterr().err


def test_backup_of_a_database_being_written_is_consistent(
        history: tuple[Runtime, int], db_url: str, tmp_path: Path) -> None:  # noqa: F811
    runtime, fid = history
    if runtime.engine.dialect.name != "sqlite":
        return
    from service.history.backup import backup_sqlite  # SQLite only

    ingest(runtime, fid, [(BASE_US + i * 1000, "screw_torque_nm", 1.0) for i in range(50_000)])
    stop = threading.Event()

    def writer() -> None:
        t = BASE_US + HOUR_US
        while not stop.is_set():
            ingest(runtime, fid, [(t + i, "screw_torque_nm", 2.0) for i in range(500)])
            t += 1000

    thread = threading.Thread(target=writer)
    thread.start()
    try:
        size = backup_sqlite(db_url, tmp_path / "live.db")
    finally:
        stop.set()
        thread.join()
    copy = sqlite3.connect(tmp_path / "live.db")
    assert copy.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    stored = copy.execute("SELECT COUNT(*) FROM readings WHERE feeder_id = ?", (fid,)).fetchone()
    rolled = copy.execute("SELECT SUM(value_count) FROM readings_1h WHERE feeder_id = ?",
                          (fid,)).fetchone()
    copy.close()
    assert size > 0 and stored[0] >= 50_000 and stored[0] % 500 == 0
    assert rolled == stored  # a snapshot: the rollups match the readings copied
