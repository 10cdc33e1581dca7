"""Sinks: the in-process pipeline, and the HTTP client whose spool survives a service restart."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx

from adapters import Reading
from adapters.sinks import HttpSink
from served import Served, served
from service.db import upgrade
from service.demo import seed_demo
from service.runtime import build_runtime
from service.settings import Settings
from test_serve import env_for, free_port

EXE = str(Path(sys.executable).with_name("plugwatch"))
T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)


def readings(n: int, offset_s: float = 0.0, feeder_id: int = 1) -> list[Reading]:
    return [Reading(feeder_id, T0 + timedelta(seconds=offset_s + i * 0.1), "reactor_pressure_pa",
                    2e5 + i, "simulator") for i in range(n)]


def test_pipeline_sink_keeps_the_good_readings_of_a_bad_batch(db_url: str, tmp_path: Path) -> None:
    runtime = build_runtime(Settings(database_url=db_url, data_dir=tmp_path), alarms=False)
    seed_demo(runtime)
    sink = runtime.sink()
    sink([*readings(3), Reading(999, T0, "reactor_pressure_pa", 1.0, "simulator")])
    assert sink.counters["stored"] == 3 and sink.counters["rejected"] == 1
    runtime.close()


def start_service(data_dir: Path, port: int) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([EXE, "serve", "--demo", "--port", str(port)],
                            env=env_for(data_dir), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    key = ""
    while not key:
        line = proc.stdout.readline()
        assert line, "service exited"
        match = re.search(r"admin API key \(shown once\): (\S+)", line)
        key = match.group(1) if match else ""
    for _ in range(100):
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz").status_code == 200:
                break
        except httpx.TransportError:
            time.sleep(0.1)
    return proc, key


def stored(service: Served | int, key: str | int) -> list[dict[str, Any]]:
    """The demo feeder's stored reactor pressure, from a served service or a port and key."""
    base, headers = ((service.base, service.admin) if isinstance(service, Served)
                     else (f"http://127.0.0.1:{service}", {"Authorization": f"Bearer {key}"}))
    r = httpx.get(f"{base}/v1/feeders/1/readings", headers=headers, params={
        "channel": "reactor_pressure_pa", "start": T0.isoformat(),
        "end": (T0 + timedelta(hours=1)).isoformat()})
    points: list[dict[str, Any]] = r.json()["points"]
    return points


def test_http_sink_spools_while_the_service_is_down_and_loses_nothing(tmp_path: Path) -> None:
    data, port = tmp_path / "data", free_port()
    upgrade(f"sqlite:///{data / 'plugwatch.db'}")
    proc, key = start_service(data, port)
    sink = HttpSink(f"http://127.0.0.1:{port}", key, tmp_path / "spool", timeout_s=2.0)
    try:
        sink(readings(50))
        proc.kill()
        proc.wait(timeout=10)
        sink(readings(50, offset_s=100))          # service down: spooled
        sink(readings(50, offset_s=200))
        assert sink.pending() == 2 and sink.counters["unreachable"] >= 1
        proc, key2 = start_service(data, port)    # restart on the same database
        sink.headers = {"Authorization": f"Bearer {key2}"}
        sink(readings(50, offset_s=300))          # drains the spool in order, then sends
        assert sink.pending() == 0 and sink.counters["drained"] == 2
        values = [p["value"] for p in stored(port, key2)]
        assert len(values) == 200
        times = [datetime.fromisoformat(p["time"]) for p in stored(port, key2)]
        assert times == [r.time for offset in (0, 100, 200, 300) for r in readings(50, offset)]
    finally:
        proc.kill()
        proc.wait(timeout=10)


def test_a_failing_sink_loses_nothing() -> None:
    """The base keeps a batch the sink refused and hands it over again on the next flush."""
    from adapters.base import AdapterOptions
    from adapters.simulator import PlantConfig, SimulatorAdapter

    got: list[Reading] = []
    calls = {"n": 0}

    def flaky(batch: Sequence[Reading]) -> None:
        calls["n"] += 1
        if calls["n"] <= 2:
            raise RuntimeError("database unavailable")
        got.extend(batch)

    adapter = SimulatorAdapter(flaky, AdapterOptions(batch_size=100, backoff_s=(0.0,)),
                               config=PlantConfig(), scenario="steady", duration_s=30.0, speed=0)
    counters = adapter.run()
    assert counters["sink_errors"] == 2
    assert len(got) == counters["received"] == 30 * 10 * 4
    assert [r.time for r in got] == sorted(r.time for r in got)


def test_pipeline_sink_counts_conflicts_apart_from_retries(db_url: str, tmp_path: Path) -> None:
    runtime = build_runtime(Settings(database_url=db_url, data_dir=tmp_path), alarms=False)
    seed_demo(runtime)
    sink = runtime.sink()
    sink(readings(5))
    sink(readings(5))                                         # a retry
    sink([Reading(1, r.time, r.channel, r.value + 1, r.source) for r in readings(2)])
    assert sink.summary() == {"stored": 5, "duplicates": 5, "conflicts": 2, "not_derived": 0,
                              "rejected": 0, "spooled": 0}
    runtime.close()


def test_http_sink_keeps_every_valid_reading_of_a_refused_batch(tmp_path: Path) -> None:
    """One reading the service refuses (422) no longer sinks its batch: the others are sent
    again and stored, each refused one is counted. A batch larger than the service takes (it
    is a setting there) is split until it fits."""
    with served(f"sqlite:///{tmp_path / 'db.sqlite'}", tmp_path,
                max_batch_readings="300") as service:
        sink = HttpSink(service.base, service.admin_key, tmp_path / "spool", timeout_s=10.0)
        batch = readings(500)
        bad = [7, 250, 499]
        for i in bad:
            batch[i] = Reading(1, batch[i].time, "reactor_pressure_pa", 1e12, "simulator")
        sink(batch)
        assert (sink.summary()["stored"], sink.summary()["rejected"]) == (497, 3)
        sink(readings(500))                     # the same again: retries, and the 3 now good
        assert sink.summary() == {"stored": 500, "rejected": 3, "duplicates": 497,
                                  "conflicts": 0, "not_derived": 0, "spooled": 0}
        assert len(stored(service, 2)) == 500
        sink.close()
