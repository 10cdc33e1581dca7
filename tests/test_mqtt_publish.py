"""The MQTT publisher against the real Mosquitto: a feeder's retained live state and its alarm
transitions in journal order, seen by an ordinary subscriber."""

from __future__ import annotations

import asyncio
import json
import threading
from datetime import UTC, datetime, timedelta
from typing import Any

import aiomqtt
from fastapi.testclient import TestClient

from brokers import publish, require_shared_broker, unique, wait_for
from conftest import DRIVE_JSON
from service.integrations.mqtt_publish import publish_forever
from service.integrations.runner import run_until_stopped
from service.runtime import Runtime

RATED_NM = DRIVE_JSON["motor_rated_torque_nm"] * DRIVE_JSON["gear_ratio"] * \
    DRIVE_JSON["drive_efficiency"]


def collect(prefix: str, into: list[tuple[str, dict[str, Any], bool]], ready: threading.Event,
            done: threading.Event) -> None:
    async def listen() -> None:
        async with aiomqtt.Client("127.0.0.1", 1883, identifier=unique("pw-sub")) as sub:
            await sub.subscribe(f"{prefix}/feeders/#", qos=1)
            ready.set()
            while not done.is_set():
                try:
                    message = await asyncio.wait_for(anext(sub.messages), 0.2)
                except TimeoutError:
                    continue
                into.append((str(message.topic), json.loads(bytes(message.payload)),
                             bool(message.retain)))

    asyncio.run(listen())


def test_state_retained_and_transitions_published(client: TestClient, ingester: dict[str, str],
                                                  reader: dict[str, str],
                                                  feeder: dict[str, Any]) -> None:
    require_shared_broker()
    runtime: Runtime = client.app.state.plugwatch  # type: ignore[attr-defined]
    prefix, fid = unique("pwpub"), feeder["id"]
    runtime.settings = runtime.settings.model_copy(update={"mqtt_topic_prefix": prefix,
                                                           "integrations_poll_s": 0.05})
    seen: list[tuple[str, dict[str, Any], bool]] = []
    ready, done, stop = threading.Event(), threading.Event(), threading.Event()
    listener = threading.Thread(target=collect, args=(prefix, seen, ready, done), daemon=True)
    listener.start()
    ready.wait(10)
    publisher = threading.Thread(target=run_until_stopped, daemon=True,
                                 args=(lambda s: publish_forever(runtime, s), stop))
    publisher.start()
    try:
        now = datetime.now(UTC)
        r = client.post("/v1/readings", headers=ingester, json={"readings": [
            {"feeder_id": fid, "time": (now - timedelta(seconds=4 - i)).isoformat(),
             "channel": "screw_torque_nm", "value": 0.99 * RATED_NM + i} for i in range(4)]})
        assert r.status_code == 200
        topic = f"{prefix}/feeders/{fid}/alarms/seizure_torque_high_high"
        wait_for(lambda: any(t == topic for t, _, _ in seen), 10.0, "the alarm transition")
        wait_for(lambda: any(t.endswith("/state") and p["channels"] for t, p, _ in seen), 10.0,
                 "the state")
    finally:
        stop.set()
        publisher.join(10)
        done.set()
        listener.join(10)
    journal = client.get("/v1/alarms/journal", headers=reader, params={"feeder_id": fid}).json()
    published = [p for t, p, _ in seen if "/alarms/" in t]
    assert [(p["rule"], p["event"]) for p in published] == \
        [(j["rule"], j["event"]) for j in journal]
    (state,) = [p for t, p, _ in seen if t.endswith("/state")][-1:]
    assert state["channels"]["screw_torque_nm"]["value"] == 0.99 * RATED_NM + 3
    assert state["load_ratio"] == (0.99 * RATED_NM + 3) / RATED_NM
    assert state["alarms"]["seizure_torque_high_high"]["active"] is True

    async def late_subscriber() -> dict[str, Any]:
        async with aiomqtt.Client("127.0.0.1", 1883, identifier=unique("pw-late")) as sub:
            await sub.subscribe(f"{prefix}/feeders/{fid}/state", qos=1)
            message = await asyncio.wait_for(anext(sub.messages), 5.0)
            assert message.retain
            retained: dict[str, Any] = json.loads(bytes(message.payload))
            return retained

    assert asyncio.run(late_subscriber()) == state
    publish([(f"{prefix}/feeders/{fid}/state", b""), (f"{prefix}/status", b"")], retain=True)
