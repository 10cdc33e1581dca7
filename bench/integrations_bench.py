"""Integrations: a /metrics scrape with 20 feeders, readings/s through Mosquitto into the
database, and the delay from ingest to an OPC UA data change.

1. Scrape: 20 feeders, each calibrated, with an hour of 1 Hz readings on three channels and a
   standing alarm, on a temporary SQLite database (and PostgreSQL with ``--postgres URL``):
   ``service.integrations.metrics.render`` timed over repeated scrapes. The target: under 50 ms.
   The ratio to a bare ``generate_latest`` of the process counters shows what the database part
   costs.
2. MQTT: the MQTT adapter subscribed on the broker at 127.0.0.1:1883 (QoS 1, persistent
   session) feeding the real pipeline; a publisher sends JSON payloads of 1 and of 100
   readings, and Sparkplug B DDATA of 10 metrics, each QoS 1; readings/s from the first publish
   to the last reading stored.
3. OPC UA: a subscribed asyncua client; a reading is posted through the pipeline, and the time
   until its data change arrives is measured, at the default refresh interval.

Writes ``integrations_bench.csv`` and ``integrations_bench.md`` to ``--out``::

    python bench/integrations_bench.py [--quick] [--out DIR] [--postgres URL]
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import datetime as dt
import json
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/integrations_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import logging  # noqa: E402

import aiomqtt  # noqa: E402
from asyncua import Client, ua  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402
from prometheus_client import generate_latest  # noqa: E402
from sqlalchemy import func, select  # noqa: E402

from adapters import AdapterOptions  # noqa: E402
from adapters.mqtt import MqttAdapter, MqttConfig  # noqa: E402
from adapters.sparkplug import DataType, Payload  # noqa: E402
from core.reading import Reading  # noqa: E402
from service.api.app import create_app  # noqa: E402
from service.auth import create_key  # noqa: E402
from service.db import upgrade  # noqa: E402
from service.integrations.metrics import PROCESS, render  # noqa: E402
from service.integrations.opcua import serve_opcua  # noqa: E402
from service.integrations.runner import run_until_stopped  # noqa: E402
from service.runtime import Runtime, build_runtime  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.tables import ReadingRow  # noqa: E402

FEEDERS = 20
GEOMETRY = {"nodes": [{"x_m": 0.0, "case_radius_m": 0.0381, "shaft_radius_m": 0.0159},
                      {"x_m": 0.25, "case_radius_m": 0.0381, "shaft_radius_m": 0.0159},
                      {"x_m": 0.33, "case_radius_m": 0.0245, "shaft_radius_m": 0.0159},
                      {"x_m": 0.5, "case_radius_m": 0.0245, "shaft_radius_m": 0.0159}],
            "hopper_end_m": 0.15, "flight_end_m": 0.33, "pitch_m": 0.0508,
            "flight_thickness_m": 0.0064}
DRIVE = {"motor_rated_torque_nm": 95.0, "gear_ratio": 25.0, "drive_efficiency": 0.92,
         "rated_screw_speed_rad_s": 6.0}
RATED_NM = 95.0 * 25.0 * 0.92


def seed_plant(runtime: Runtime, seconds: int) -> tuple[TestClient, dict[str, str], list[int]]:
    """20 calibrated feeders with ``seconds`` of 1 Hz readings and a standing alarm each."""
    with runtime.sessions() as session:
        key = create_key(session, "bench", ["admin"], runtime.settings.secret_key)
        session.commit()
    headers = {"Authorization": f"Bearer {key}"}
    client = TestClient(create_app(runtime))
    fs = client.post("/v1/feedstocks", headers=headers, json={
        "name": "corn stover", "wall_friction_angle_deg": 21.8,
        "internal_friction_angle_deg": 50.0}).json()
    start = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=seconds + 10)
    ids = []
    for n in range(FEEDERS):
        feeder = client.post("/v1/feeders", headers=headers, json={
            "name": f"feeder {n + 1:02d}", "geometry": GEOMETRY, "drive": DRIVE,
            "feedstock_id": fs["id"], "max_plug_pressure_pa": 5e6}).json()
        fid = feeder["id"]
        rows = []
        for t in range(seconds):
            at = (start + dt.timedelta(seconds=t)).isoformat()
            rows += [{"feeder_id": fid, "time": at, "channel": "reactor_pressure_pa",
                      "value": 2.5e5 + t % 7},
                     {"feeder_id": fid, "time": at, "channel": "screw_speed_rad_s",
                      "value": 5.0},
                     {"feeder_id": fid, "time": at, "channel": "screw_torque_nm",
                      "value": (0.96 * RATED_NM) if t > seconds - 5 else 100.0 + t % 5}]
        for i in range(0, len(rows), 5000):
            client.post("/v1/readings", headers=headers, json={"readings": rows[i:i + 5000]})
        client.post(f"/v1/feeders/{fid}/calibration", headers=headers, json={
            "start": start.isoformat(),
            "end": (start + dt.timedelta(seconds=seconds // 2)).isoformat()})
        ids.append(fid)
    return client, headers, ids


def timed(action: Callable[[], object], repeats: int) -> list[float]:
    samples = []
    for _ in range(repeats):
        begin = time.perf_counter()
        action()
        samples.append((time.perf_counter() - begin) * 1000)
    return samples


def scrape_figures(url: str, seconds: int, repeats: int) -> dict[str, Any]:
    upgrade(url)
    runtime = build_runtime(Settings(database_url=url))
    try:
        with runtime.sessions() as session:
            if session.scalar(select(func.count()).select_from(ReadingRow)):
                raise SystemExit(f"{url}: the benchmark needs an empty database")
        seed_plant(runtime, seconds)
        render(runtime)  # warm: the model's per-pascal result cached, connections pooled
        scrape = timed(lambda: render(runtime), repeats)
        bare = timed(lambda: generate_latest(PROCESS), repeats)
        size = len(render(runtime))
        with runtime.sessions() as session:
            stored = session.scalar(select(func.count()).select_from(ReadingRow))
    finally:
        runtime.close()
    return {"engine": url.split(":")[0], "feeders": FEEDERS, "readings": stored,
            "bytes": size, "median_ms": statistics.median(scrape),
            "p95_ms": sorted(scrape)[int(0.95 * len(scrape)) - 1], "max_ms": max(scrape),
            "bare_median_ms": statistics.median(bare)}


# ---------------------------------------------------------------------------- MQTT

def mqtt_figures(url: str, messages: int) -> list[dict[str, Any]]:
    upgrade(url)
    runtime = build_runtime(Settings(database_url=url))
    try:
        _, _, (fid, *_) = seed_plant(runtime, 1)
        return [mqtt_case(runtime, fid, kind, per_message, messages)
                for kind, per_message in (("json", 1), ("json", 100), ("sparkplug", 10))]
    finally:
        runtime.close()


def mqtt_case(runtime: Runtime, fid: int, kind: str, per_message: int,
              messages: int) -> dict[str, Any]:
    tag = uuid.uuid4().hex[:8]
    config = MqttConfig(feeder_id=fid, topic_prefix=f"pwbench-{tag}",
                        sparkplug_group=f"pwbench-{tag}", sparkplug_node="edge",
                        sparkplug_device="drive", client_id=f"pwbench-{tag}")
    adapter = MqttAdapter(runtime.sink(), AdapterOptions(flush_interval_s=0.05), config=config)
    stop = threading.Event()
    thread = threading.Thread(target=adapter.run, args=(stop,), daemon=True)
    thread.start()
    while not adapter.subscribed:
        time.sleep(0.01)
    base_us = int((time.time() - 86400) * 1e6) // 1000 * 1000
    payloads = [encode(kind, base_us + m * per_message * 1000, per_message)
                for m in range(messages)]
    topic = (config.json_topic if kind == "json"
             else f"spBv1.0/{config.sparkplug_group}/DDATA/edge/drive")
    births = [] if kind == "json" else [
        (f"spBv1.0/{config.sparkplug_group}/NBIRTH/edge", spark_birth(0, [])),
        (f"spBv1.0/{config.sparkplug_group}/DBIRTH/edge/drive",
         spark_birth(1, [("screw_torque_nm", 1)]))]
    expected = messages * per_message
    begin = time.perf_counter()
    asyncio.run(publish(births + [(topic or "", p) for p in payloads],
                        lambda: stored_since(runtime, fid, base_us) // per_message))
    published = time.perf_counter() - begin
    while stored_since(runtime, fid, base_us) < expected:
        time.sleep(0.01)
        if time.perf_counter() - begin > 120:
            break
    elapsed = time.perf_counter() - begin
    stop.set()
    thread.join(10)
    adapter.end_session()
    got = stored_since(runtime, fid, base_us)
    delete_since(runtime, fid, base_us)
    return {"payload": f"{kind} × {per_message}", "messages": messages, "readings": got,
            "lost": expected - got, "publish_s": published, "seconds": elapsed,
            "readings_per_s": got / elapsed, "messages_per_s": messages / elapsed}


def encode(kind: str, first_us: int, count: int) -> bytes:
    if kind == "json":
        readings = [{"channel": "screw_torque_nm", "value": 100.0 + i % 10,
                     "time": dt.datetime.fromtimestamp((first_us + i * 1000) / 1e6,
                                                       dt.UTC).isoformat()}
                    for i in range(count)]
        return json.dumps(readings[0] if count == 1 else {"readings": readings}).encode()
    payload = Payload(timestamp=first_us // 1000, seq=2 + (first_us // 10_000) % 254)
    for i in range(count):
        payload.metrics.add(alias=1, timestamp=first_us // 1000 + i, datatype=DataType.Double,
                            double_value=100.0 + i)
    return payload.SerializeToString()


def spark_birth(seq: int, metrics: list[tuple[str, int]]) -> bytes:
    payload = Payload(timestamp=int(time.time() * 1000), seq=seq)
    payload.metrics.add(name="bdSeq", datatype=DataType.Int64, long_value=0)
    for name, alias in metrics:
        payload.metrics.add(name=name, alias=alias, datatype=DataType.Double, is_null=True)
    return payload.SerializeToString()


AHEAD = 500
"""The publisher stays at most this many messages ahead of what is stored: the broker keeps
1000 queued QoS 1 messages per subscriber by default (Mosquitto's max_queued_messages) and drops
the rest, so an unpaced publisher would measure the broker's queue, not the throughput"""


async def publish(messages: list[tuple[str, bytes]], consumed: Callable[[], int]) -> None:
    async with aiomqtt.Client("127.0.0.1", 1883, identifier=f"pwbench-pub-{uuid.uuid4().hex}",
                              max_inflight_messages=100) as client:
        for start in range(0, len(messages), 100):
            while start - await asyncio.to_thread(consumed) > AHEAD:
                await asyncio.sleep(0.005)
            await asyncio.gather(*(client.publish(topic, body, qos=1)
                                   for topic, body in messages[start:start + 100]))


def stored_since(runtime: Runtime, fid: int, since_us: int) -> int:
    with runtime.sessions() as session:
        return int(session.scalar(select(func.count()).select_from(ReadingRow).where(
            ReadingRow.feeder_id == fid, ReadingRow.ts_us >= since_us,
            ReadingRow.ts_us < since_us + 86_000_000_000)) or 0)


def delete_since(runtime: Runtime, fid: int, since_us: int) -> None:
    with runtime.sessions() as session:
        session.query(ReadingRow).filter(ReadingRow.feeder_id == fid,
                                         ReadingRow.ts_us >= since_us,
                                         ReadingRow.ts_us < since_us + 86_000_000_000).delete()
        session.commit()


# --------------------------------------------------------------------------- OPC UA

def opcua_figures(url: str, samples: int) -> dict[str, Any]:
    upgrade(url)
    port = 48400 + os.getpid() % 1000
    settings = Settings(database_url=url, opcua_endpoint=f"opc.tcp://127.0.0.1:{port}/pw/")
    runtime = build_runtime(settings)
    stop = threading.Event()
    try:
        _, _, (fid, *_) = seed_plant(runtime, 1)
        with runtime.sessions() as session:
            key = create_key(session, "bench-opc", ["read"], settings.secret_key)
            session.commit()
        server = threading.Thread(target=run_until_stopped, daemon=True,
                                  args=(lambda s: serve_opcua(runtime, s), stop))
        server.start()
        delays = asyncio.run(opcua_delays(runtime, port, key, fid, samples))
    finally:
        stop.set()
        runtime.close()
    ordered = sorted(delays)
    return {"samples": len(delays), "poll_s": settings.integrations_poll_s,
            "median_ms": statistics.median(delays), "p99_ms": ordered[int(0.99 * len(ordered))
                                                                        - 1],
            "max_ms": ordered[-1]}


async def opcua_delays(runtime: Runtime, port: int, key: str, fid: int,
                       samples: int) -> list[float]:
    arrived: dict[float, float] = {}

    class Handler:
        def datachange_notification(self, node: Any, value: Any, data: Any) -> None:
            arrived[value] = time.perf_counter()

    for _ in range(200):
        try:
            client = Client(f"opc.tcp://127.0.0.1:{port}/pw/", timeout=10)
            client.set_user("bench")
            client.set_password(key)
            await client.connect()
            break
        except OSError:
            await asyncio.sleep(0.1)
    try:
        idx = await client.get_namespace_index("urn:plugwatch:feeders")
        subscription = await client.create_subscription(10, Handler())
        await subscription.subscribe_data_change(
            client.get_node(ua.NodeId(f"feeder/{fid}/Torque/ActualValue", idx)))
        delays = []
        for i in range(samples):
            value = 200.0 + i
            sent = time.perf_counter()
            await asyncio.to_thread(runtime.pipeline.ingest, [Reading(
                fid, dt.datetime.now(dt.UTC), "screw_torque_nm", value, "http")])
            while value not in arrived and time.perf_counter() - sent < 5:
                await asyncio.sleep(0.002)
            if value in arrived:
                delays.append((arrived[value] - sent) * 1000)
            await asyncio.sleep(0.05)
        return delays
    finally:
        await client.disconnect()


# ---------------------------------------------------------------------------- report

def machine() -> str:
    cpu = next((line.split(":", 1)[1].strip() for line in
                Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor() or "unknown CPU")
    return (f"{platform.machine()}, {cpu}, {os.cpu_count()} cores (shared); Python "
            f"{platform.python_version()}")


def write_report(out: Path, scrapes: list[dict[str, Any]], mqtt: list[dict[str, Any]],
                 opc: dict[str, Any], quick: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with (out / "integrations_bench.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["part", "case", "figure", "value"])
        for s in scrapes:
            for k in ("median_ms", "p95_ms", "max_ms", "bare_median_ms", "bytes"):
                writer.writerow(["scrape", s["engine"], k, f"{s[k]:.3f}"])
        for m in mqtt:
            for k in ("readings", "lost", "seconds", "readings_per_s"):
                writer.writerow(["mqtt", m["payload"], k, f"{m[k]:.3f}"])
        for k in ("median_ms", "p99_ms", "max_ms"):
            writer.writerow(["opcua", "data change", k, f"{opc[k]:.3f}"])
    lines = [
        "# Integrations benchmark", "",
        f"- Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; run: `python "
        f"bench/integrations_bench.py{' --quick' if quick else ''}`",
        f"- Machine: {machine()}", "",
        f"## /metrics scrape, {FEEDERS} feeders (target: under 50 ms)", "",
        "| engine | readings stored | exposition [B] | median [ms] | p95 [ms] | max [ms] | "
        "process counters alone [ms] | ratio |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {s['engine']} | {s['readings']} | {s['bytes']} | {s['median_ms']:.1f} | "
              f"{s['p95_ms']:.1f} | {s['max_ms']:.1f} | {s['bare_median_ms']:.2f} | "
              f"{s['median_ms'] / s['bare_median_ms']:.0f}× |" for s in scrapes]
    lines += ["", "## MQTT → Mosquitto (127.0.0.1:1883) → adapter → pipeline → SQLite", "",
              "| payload | messages | readings stored | lost | publish [s] | total [s] | "
              "readings/s | messages/s |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {m['payload']} | {m['messages']} | {m['readings']} | {m['lost']} | "
              f"{m['publish_s']:.2f} | {m['seconds']:.2f} | {m['readings_per_s']:.0f} | "
              f"{m['messages_per_s']:.0f} |" for m in mqtt]
    lines += ["", f"## OPC UA: ingest → data change (refresh every {opc['poll_s']:g} s)", "",
              "| samples | median [ms] | p99 [ms] | max [ms] |", "|---|---|---|---|",
              f"| {opc['samples']} | {opc['median_ms']:.0f} | {opc['p99_ms']:.0f} | "
              f"{opc['max_ms']:.0f} |", ""]
    (out / "integrations_bench.md").write_text("\n".join(lines))
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--quick", action="store_true", help="smaller plant, fewer samples")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "docs" / "benchmarks")
    parser.add_argument("--postgres", help="also time the scrape on this PostgreSQL URL")
    args = parser.parse_args(argv)
    logging.getLogger("mqtt").setLevel(logging.ERROR)  # aiomqtt's "pending publish calls"
    seconds, repeats = (300, 20) if args.quick else (3600, 100)
    with tempfile.TemporaryDirectory() as tmp:
        scrapes = [scrape_figures(f"sqlite:///{tmp}/scrape.db", seconds, repeats)]
        if args.postgres:
            scrapes.append(scrape_figures(args.postgres, seconds, repeats))
        mqtt = mqtt_figures(f"sqlite:///{tmp}/mqtt.db", 200 if args.quick else 2000)
        opc = opcua_figures(f"sqlite:///{tmp}/opcua.db", 20 if args.quick else 100)
    write_report(args.out, scrapes, mqtt, opc, args.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
