"""The MQTT adapter against real Mosquitto brokers: JSON topics and Sparkplug B (births,
aliases, sequence numbers, deaths, rebirth requests) into the one ingest pipeline, on both
engines; a broker restart mid-stream loses no acknowledged reading."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import aiomqtt
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from adapters import AdapterConfigError, AdapterOptions, adapter_class
from adapters.mqtt import MqttAdapter, MqttConfig
from adapters.sparkplug import DataType, Payload, decode
from brokers import (
    PrivateBroker,
    answers,
    publish,
    require_shared_broker,
    unique,
    wait_for,
)
from service.runtime import Runtime

T0 = (datetime.now(UTC) - timedelta(minutes=30)).replace(microsecond=0)
FAST = AdapterOptions(flush_interval_s=0.05, receive_timeout_s=0.05, backoff_s=(0.1, 0.2, 0.5))


def ms(seconds: float) -> int:
    return int((T0 + timedelta(seconds=seconds)).timestamp() * 1000)


def stored(runtime: Runtime, feeder_id: int, channel: str) -> list[tuple[int, float]]:
    code = {"screw_torque_nm": 1, "reactor_pressure_pa": 3, "screw_speed_rad_s": 4}[channel]
    with runtime.engine.connect() as conn:
        rows = conn.execute(text("SELECT ts_us, value FROM readings WHERE feeder_id = :f AND "
                                 "channel = :c ORDER BY ts_us"), {"f": feeder_id, "c": code})
        return [(int(r.ts_us), float(r.value)) for r in rows]


def until_stored(runtime: Runtime, feeder_id: int, channel: str,
                 n: int) -> list[tuple[int, float]]:
    """The channel's stored readings once there are at least ``n`` of them (10 s at most)."""
    wait_for(lambda: len(stored(runtime, feeder_id, channel)) >= n, 10.0, f"{n} {channel}")
    return stored(runtime, feeder_id, channel)


@pytest.fixture
def runtime(client: TestClient) -> Runtime:
    require_shared_broker()
    found: Runtime = client.app.state.plugwatch  # type: ignore[attr-defined]
    return found


@contextmanager
def running(adapter: MqttAdapter) -> Iterator[MqttAdapter]:
    stop = threading.Event()
    thread = threading.Thread(target=adapter.run, args=(stop,), daemon=True)
    thread.start()
    wait_for(lambda: adapter.subscribed, 10.0, "the adapter to subscribe")
    try:
        yield adapter
    finally:
        stop.set()
        thread.join(10)
        if answers(adapter.config.host, adapter.config.port):
            adapter.end_session()


def test_registered_and_configured_with_named_errors() -> None:
    assert adapter_class("mqtt") is MqttAdapter
    MqttAdapter.check_config({"feeder_id": 3, "sparkplug_group": "g", "sparkplug_node": "n"})
    for bad, field in (({"feeder_id": 3, "sparkplug_group": "g"}, "mqtt.sparkplug_node"),
                       ({"feeder_id": 3, "topic_prefix": "a/#"}, "mqtt.topic"),
                       ({"feeder_id": 3, "metrics": {"T": "torque"}}, "mqtt.metrics"),
                       ({"feeder_id": 3, "colour": 1}, "mqtt: unknown field 'colour'")):
        with pytest.raises(AdapterConfigError, match=field):
            MqttAdapter.check_config(bad)


def test_json_topics_into_the_pipeline(runtime: Runtime, feeder: dict[str, Any]) -> None:
    fid, prefix = feeder["id"], unique("pwtest")
    config = MqttConfig(feeder_id=fid, topic_prefix=prefix, client_id=unique("pw-json"))
    topic = config.json_topic
    assert topic == f"{prefix}/feeders/{fid}/readings"
    one = {"channel": "screw_torque_nm", "value": 3100.5, "time": (T0).isoformat()}
    many = {"readings": [{"channel": "reactor_pressure_pa", "value": 2.7e5 + i,
                          "time": (T0 + timedelta(seconds=i)).isoformat()} for i in range(3)]}
    bad = [b"not json", json.dumps({"channel": "screw_torque_nm", "value": "high",
                                    "time": T0.isoformat()}).encode(),
           json.dumps({"channel": "screw_torque_nm", "value": 1.0,
                       "time": "2026-01-01T00:00:00"}).encode()]
    with running(MqttAdapter(runtime.sink(), FAST, config=config)) as adapter:
        publish([(topic, json.dumps(one).encode()), *((topic, b) for b in bad),
                 (topic, json.dumps(many).encode())])
        pressures = until_stored(runtime, fid, "reactor_pressure_pa", 3)
        assert [v for _, v in pressures] == [2.7e5, 2.7e5 + 1, 2.7e5 + 2]
        assert stored(runtime, fid, "screw_torque_nm") == [(int(T0.timestamp() * 1e6), 3100.5)]
        assert adapter.counters["bad_payload:json"] == 3
        assert adapter.counters["frames"] == 5
    # the session was ended on the way out: what is published now is queued for nobody
    publish([(topic, json.dumps({**one, "value": 1.0}).encode())])
    with running(MqttAdapter(runtime.sink(), FAST, config=config)) as again:
        publish([(topic, json.dumps({**one, "value": 2.0, "time": many["readings"][2]["time"]})
                  .encode())])
        until_stored(runtime, fid, "screw_torque_nm", 2)
        assert again.counters["frames"] == 1
    assert [v for _, v in stored(runtime, fid, "screw_torque_nm")] == [3100.5, 2.0]


def birth(seq: int, bd_seq: int, *metrics: tuple[str, int, int]) -> bytes:
    payload = Payload(timestamp=ms(0), seq=seq)
    payload.metrics.add(name="bdSeq", datatype=DataType.Int64, long_value=bd_seq)
    for name, alias, datatype in metrics:
        payload.metrics.add(name=name, alias=alias, datatype=datatype, timestamp=ms(0),
                            is_null=True)
    return payload.SerializeToString()


def data(seq: int, at_s: float, **by_alias: Any) -> bytes:
    payload = Payload(timestamp=ms(at_s), seq=seq)
    for alias, value in by_alias.items():
        metric = payload.metrics.add(alias=int(alias[1:]), timestamp=ms(at_s))
        metric.MergeFrom(value)
    return payload.SerializeToString()


def test_sparkplug_births_aliases_sequence_and_rebirth(runtime: Runtime,
                                                       feeder: dict[str, Any]) -> None:
    fid, group, node = feeder["id"], unique("pwgroup"), "edge1"
    config = MqttConfig(feeder_id=fid, topic_prefix="", sparkplug_group=group,
                        sparkplug_node=node, sparkplug_device="drive",
                        metrics={"Drive/Torque": "screw_torque_nm",
                                 "Drive/Speed": "screw_speed_rad_s"},
                        client_id=unique("pw-spb"))
    base = f"spBv1.0/{group}"
    torque = Payload.Metric(datatype=DataType.Float, float_value=3012.5)
    reverse = Payload.Metric(datatype=DataType.Int32, int_value=(1 << 32) - 3)  # −3 rad/s
    commands: list[bytes] = []

    async def listen_for_rebirth() -> None:
        async with aiomqtt.Client("127.0.0.1", 1883, identifier=unique("pw-ncmd")) as listener:
            await listener.subscribe(f"{base}/NCMD/{node}", qos=1)
            async for message in listener.messages:
                commands.append(bytes(message.payload))
                return

    listener = threading.Thread(target=asyncio.run, args=(listen_for_rebirth(),), daemon=True)
    listener.start()
    with running(MqttAdapter(runtime.sink(), FAST, config=config)) as adapter:
        publish([
            (f"{base}/DDATA/{node}/drive", data(0, 0, a1=torque)),  # before any birth
            (f"{base}/NBIRTH/{node}", birth(0, 7)),
            (f"{base}/DBIRTH/{node}/drive", birth(1, 7, ("Drive/Torque", 1, DataType.Float),
                                                  ("Drive/Speed", 2, DataType.Int32))),
            (f"{base}/DDATA/{node}/drive", data(2, 1, a1=torque, a2=reverse)),
            (f"{base}/DDATA/{node}/pump", data(3, 2, a1=torque)),  # another device of the node
            (f"{base}/DDATA/{node}/drive", data(9, 3, a1=torque)),  # gap: 4 … 8 lost
            (f"{base}/DDATA/{node}/drive", data(10, 4, a9=torque)),  # unknown alias
            (f"{base}/NDEATH/{node}", birth(0, 6)),  # stale death (old bdSeq): ignored
            (f"{base}/DDATA/{node}/drive", data(11, 5, a1=torque)),
            (f"{base}/NDEATH/{node}", birth(0, 7)),
            (f"{base}/DDATA/{node}/drive", data(12, 6, a1=torque)),  # after death
            (f"{base}/DDATA/{node}/drive", b"\xff\xff not protobuf"),
        ])
        torques = until_stored(runtime, fid, "screw_torque_nm", 3)
        assert torques == [(ms(s) * 1000, 3012.5) for s in (1, 3, 5)]
        assert stored(runtime, fid, "screw_speed_rad_s") == [(ms(1) * 1000, -3.0)]
        wait_for(lambda: adapter.counters["bad_payload:sparkplug"] == 1, 5.0, "the bad payload")
        assert adapter.counters["births"] == 2 and adapter.counters["node_deaths"] == 1
        assert adapter.counters["sequence_gap"] == 1
        assert adapter.counters["unknown_alias"] == 3  # before birth, alias 9, after death
        assert adapter.counters["rebirth_requests"] >= 1
        listener.join(10)
    (command,) = commands
    (rebirth,) = decode(command).metrics
    assert rebirth.name == "Node Control/Rebirth" and rebirth.boolean_value is True


def test_broker_restart_loses_no_acknowledged_reading(runtime: Runtime, feeder: dict[str, Any],
                                                      tmp_path: Path) -> None:
    """A private broker is stopped and started mid-stream; the publisher retries what the broker
    did not acknowledge; every acknowledged reading reaches the database exactly once."""
    broker = PrivateBroker(tmp_path)
    broker.start()
    fid = feeder["id"]
    config = MqttConfig(feeder_id=fid, port=broker.port, topic_prefix=unique("pwrestart"),
                        client_id=unique("pw-restart"))
    topic, total, acked = config.json_topic or "", 400, []

    def message(i: int) -> bytes:
        return json.dumps({"channel": "screw_torque_nm", "value": float(i),
                           "time": (T0 + timedelta(seconds=i)).isoformat()}).encode()

    async def stream() -> None:
        i, restarted = 0, False
        while i < total:
            try:
                async with aiomqtt.Client("127.0.0.1", broker.port,
                                          identifier=unique("pw-pub"), timeout=3.0) as pub:
                    while i < total:
                        if i == total // 2 and not restarted:
                            broker.stop()
                            broker.start()
                            restarted = True
                        await pub.publish(topic, message(i), qos=1)
                        acked.append(i)
                        i += 1
            except aiomqtt.MqttError:
                await asyncio.sleep(0.2)

    try:
        with running(MqttAdapter(runtime.sink(), FAST, config=config)) as adapter:
            asyncio.run(stream())
            wait_for(lambda: len(stored(runtime, fid, "screw_torque_nm")) >= len(acked), 30.0,
                     "every acknowledged reading")
            assert adapter.counters["reconnects"] >= 1
    finally:
        broker.stop()
    values = [v for _, v in stored(runtime, fid, "screw_torque_nm")]
    assert values == [float(i) for i in acked] and len(acked) == total
