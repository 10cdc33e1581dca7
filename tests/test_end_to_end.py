"""The proof of issue 5, on both engines: a simulated seizure over the virtual CAN bus, and a
blown plug over HTTP, each ending as a signed webhook at a real receiver."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from standardwebhooks.webhooks import Webhook

from adapters.can import CanAdapter
from adapters.sim_can import CanSendSink, demo_can_config
from adapters.simulator import PlantConfig, SimulatorAdapter
from adapters.sinks import HttpSink
from receiver import LOOPBACK, Receiver
from service.db import make_engine
from service.sinks import PipelineSink
from service.webhooks.dispatcher import DispatchConfig, Dispatcher


def subscribe(client: TestClient, admin: dict[str, str], url: str, rule: str) -> str:
    made = client.post("/v1/webhooks", headers=admin, json={
        "url": url, "format": "plugwatch", "filters": {"rules": [rule],
                                                       "transitions": ["activated"]}})
    assert made.status_code == 201, made.text
    secret: str = made.json()["secret"]
    return secret


def deliver(db_url: str, receiver: Receiver, count: int) -> None:
    engine = make_engine(db_url)
    with Dispatcher(engine, DispatchConfig(schedule_s=(0.05,),
                                           destinations=LOOPBACK)) as dispatcher:
        deadline = time.monotonic() + 20
        while len(receiver.requests) < count and time.monotonic() < deadline:
            dispatcher.run_once()
            time.sleep(0.02)
    engine.dispose()
    assert len(receiver.requests) >= count


def test_seizure_over_the_virtual_can_bus(client: TestClient, db_url: str,
                                          admin: dict[str, str], reader: dict[str, str],
                                          feeder: dict[str, Any]) -> None:
    """densification_seizure → DBC frames on a virtual bus → CanAdapter → ingest pipeline →
    seizure_torque_high_high → signed webhook."""
    bus = f"e2e-{uuid.uuid4().hex[:8]}"
    config = demo_can_config(feeder["id"], "virtual", bus)
    with Receiver() as receiver:
        secret = subscribe(client, admin, receiver.url, "seizure_torque_high_high")
        listener = CanAdapter(PipelineSink(client.app.state.plugwatch.pipeline),  # type: ignore[attr-defined]
                              config=config)
        stop = threading.Event()
        thread = threading.Thread(target=listener.run, args=(stop,))
        thread.start()
        time.sleep(0.2)
        from adapters.can import CanConfig

        can_sink = CanSendSink(CanConfig.from_dict(config))
        sender = SimulatorAdapter(can_sink, config=PlantConfig(feeder_id=feeder["id"]),
                                  scenario="densification_seizure", duration_s=660.0, speed=0)
        sender.run()
        can_sink.close()
        deadline, seen = time.monotonic() + 90, -1
        while listener.counters["received"] != seen and time.monotonic() < deadline:
            seen = listener.counters["received"]  # wait until the bus has gone quiet
            time.sleep(1.0)
        stop.set()
        thread.join(10)
        deliver(db_url, receiver, 1)
    alarms = {a["rule"]: a for a in client.get("/v1/alarms", headers=reader).json()}
    assert alarms["seizure_torque_high_high"]["priority"] == "critical"
    assert "seizure_torque_high" in alarms
    (request,) = receiver.requests
    Webhook(secret).verify(request.body, request.headers)
    event = request.json()
    assert (event["alarm"]["rule"], event["transition"]) == ("seizure_torque_high_high",
                                                             "activated")
    counts = client.get(f"/v1/feeders/{feeder['id']}/readings", headers=reader, params={
        "channel": "motor_torque_pct", "start": "2000-01-01T00:00:00Z", "limit": 100000}).json()
    assert {p["source"] for p in counts["points"]} == {"can"}


def test_blown_plug_over_http(client: TestClient, db_url: str, admin: dict[str, str],
                              reader: dict[str, str], ingester: dict[str, str],
                              feeder: dict[str, Any], tmp_path: Path) -> None:
    """blown_plug → HttpSink → POST /v1/readings → blowback_blown_plug → signed webhook."""
    with Receiver() as receiver:
        secret = subscribe(client, admin, receiver.url, "blowback_blown_plug")
        key = ingester["Authorization"].removeprefix("Bearer ")
        sink = HttpSink("http://testserver", key, tmp_path / "spool", client=client)
        SimulatorAdapter(sink, config=PlantConfig(feeder_id=feeder["id"]),
                         scenario="blown_plug", duration_s=420.0, speed=0).run()
        assert sink.counters["sent_batches"] > 0 and sink.pending() == 0
        deliver(db_url, receiver, 1)
    (request,) = receiver.requests
    Webhook(secret).verify(request.body, request.headers)
    assert request.json()["alarm"]["priority"] == "critical"
    journal = client.get("/v1/alarms/journal", headers=reader, params={
        "rule": "blowback_blown_plug", "start": "2000-01-01T00:00:00Z"}).json()
    assert journal[0]["event"] == "activated" and journal[0]["actor"] == "engine"
