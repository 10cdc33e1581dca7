"""The OPC UA server with asyncua's own client: log in with an API key, browse, read values that
match the REST API, a data change after ingest, an alarm event for a simulated seizure, the
Acknowledge method and its journal entry."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from asyncua import Client, ua
from fastapi.testclient import TestClient

from brokers import answers, free_port, wait_for
from conftest import DRIVE_JSON, make_key
from service.integrations.opcua import NAMESPACE, SEVERITY, serve_opcua
from service.integrations.runner import run_until_stopped
from service.runtime import Runtime
from service.settings import Settings

RATED_NM = DRIVE_JSON["motor_rated_torque_nm"] * DRIVE_JSON["gear_ratio"] * \
    DRIVE_JSON["drive_efficiency"]


@contextmanager
def opcua_server(runtime: Runtime) -> Iterator[str]:
    port = free_port()
    endpoint = f"opc.tcp://127.0.0.1:{port}/plugwatch/"
    runtime.settings = runtime.settings.model_copy(update={"opcua_endpoint": endpoint,
                                                           "integrations_poll_s": 0.05})
    stop = threading.Event()
    thread = threading.Thread(target=run_until_stopped, daemon=True,
                              args=(lambda s: serve_opcua(runtime, s), stop))
    thread.start()
    wait_for(lambda: answers("127.0.0.1", port), 20.0, "the OPC UA server")
    try:
        yield endpoint
    finally:
        stop.set()
        thread.join(20)


def post_now(client: TestClient, headers: dict[str, str], fid: int,
             rows: list[tuple[str, float]], step_s: float = 0.1, ago_s: float = 0.0) -> None:
    """``rows`` ``step_s`` apart, the last one ``ago_s`` ago."""
    end = datetime.now(UTC) - timedelta(seconds=ago_s)
    times = [end - timedelta(seconds=(len(rows) - 1 - i) * step_s) for i in range(len(rows))]
    r = client.post("/v1/readings", headers=headers, json={"readings": [
        {"feeder_id": fid, "time": t.isoformat(), "channel": c, "value": v}
        for t, (c, v) in zip(times, rows, strict=True)]})
    assert r.status_code == 200, r.text


def key_of(headers: dict[str, str]) -> str:
    return headers["Authorization"].removeprefix("Bearer ")


class Collector:
    """asyncua subscription handler: data changes and events, with their arrival times."""

    def __init__(self) -> None:
        self.changes: list[tuple[float, Any]] = []
        self.events: list[Any] = []

    def datachange_notification(self, node: Any, value: Any, data: Any) -> None:
        self.changes.append((time.monotonic(), value))

    def event_notification(self, event: Any) -> None:
        self.events.append(event)


async def until(check: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.02)


@pytest.fixture
def runtime(client: TestClient) -> Runtime:
    found: Runtime = client.app.state.plugwatch  # type: ignore[attr-defined]
    return found


def test_keys_log_in_and_nothing_else_does(runtime: Runtime, settings: Settings,
                                           reader: dict[str, str]) -> None:
    async def attempt(password: str | None) -> bool:
        client = Client(endpoint, timeout=5)
        if password is not None:
            client.set_user("plant")
            client.set_password(password)
        try:
            async with client:
                return True
        except Exception:  # asyncua raises its BadUserAccessDenied / BadIdentityTokenInvalid
            return False

    with opcua_server(runtime) as endpoint:
        assert asyncio.run(attempt(key_of(reader)))
        assert not asyncio.run(attempt(None))
        assert not asyncio.run(attempt("pw_000000000000_not-a-key"))
        assert not asyncio.run(attempt(key_of(make_key(settings, "ingest"))))


async def refused_to_a_reader_key(endpoint: str, key: str, alarm: Any) -> None:
    """Acknowledging is an operator's act: a read key's session is refused."""
    opc = Client(endpoint, timeout=10)
    opc.set_user("dashboard")
    opc.set_password(key)
    async with opc:
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await opc.get_node(alarm.NodeId).call_method(
                ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge),
                ua.Variant(alarm.EventId, ua.VariantType.ByteString),
                ua.LocalizedText("a reader tries"))


def test_browse_read_subscribe_alarm_and_acknowledge(client: TestClient, runtime: Runtime,
                                                     ingester: dict[str, str],
                                                     reader: dict[str, str],
                                                     operator: dict[str, str],
                                                     calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    post_now(client, ingester, fid, [("reactor_pressure_pa", 2.6e5), ("screw_torque_nm", 100.0),
                                     ("screw_speed_rad_s", 5.0)], ago_s=8.0)
    status = client.get(f"/v1/feeders/{fid}/status", headers=reader).json()
    prediction = client.get(f"/v1/feeders/{fid}/prediction", headers=reader).json()["result"]
    k = calibrated["calibration"]["k"]

    async def session(endpoint: str) -> dict[str, Any]:
        opc = Client(endpoint, timeout=10)
        opc.set_user("control room")
        opc.set_password(key_of(operator))
        async with opc:
            idx = await opc.get_namespace_index(NAMESPACE)
            root = await opc.nodes.objects.get_child([f"{idx}:PlugWatch", f"{idx}:Feeders"])
            (feeder_node,) = await root.get_children()
            assert (await feeder_node.read_browse_name()).Name == calibrated["name"]
            groups = {(await c.read_browse_name()).Name for c in await feeder_node.get_children()}
            assert {"Torque", "Speed", "PlugPressure", "ReactorPressure", "Calibration",
                    "Alarms"} <= groups

            def node(path: str) -> Any:
                return opc.get_node(ua.NodeId(f"feeder/{fid}/{path}", idx))

            actual = node("Torque/ActualValue")
            for _ in range(100):
                if await actual.read_value() == 100.0:
                    break
                await asyncio.sleep(0.05)
            found = {p: await node(p).read_value() for p in (
                "Torque/ActualValue", "Torque/ExpectedValue", "Speed/ActualValue",
                "ReactorPressure/ActualValue", "PlugPressure/Predicted", "Calibration/K",
                "Torque/LoadRatio")}
            units = await node("Torque/ActualValue/EngineeringUnits").read_value()
            assert units.UnitId == (ord("N") << 8) | ord("U")

            handler = Collector()
            subscription = await opc.create_subscription(50, handler)
            await subscription.subscribe_data_change(actual)
            server_node = opc.get_node(ua.ObjectIds.Server)
            await subscription.subscribe_events(server_node, ua.ObjectIds.AlarmConditionType)
            await until(lambda: handler.changes, 5.0, "the initial value")
            posted = time.monotonic()
            post_now(client, ingester, fid, [("screw_torque_nm", 0.99 * RATED_NM + i)
                                             for i in range(4)], step_s=1.0)
            await until(lambda: any(v == 0.99 * RATED_NM + 3 for _, v in handler.changes), 5.0,
                        "the data change")
            arrived = next(t for t, v in handler.changes if v == 0.99 * RATED_NM + 3)
            await until(lambda: any(e.ConditionName == "seizure_torque_high_high"
                                    for e in handler.events), 5.0, "the alarm event")
            alarm = next(e for e in handler.events
                         if e.ConditionName == "seizure_torque_high_high")
            condition = opc.get_node(alarm.NodeId)
            await refused_to_a_reader_key(endpoint, key_of(reader), alarm)
            result = await condition.call_method(
                ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge),
                ua.Variant(alarm.EventId, ua.VariantType.ByteString),
                ua.LocalizedText("seen on the SCADA"))
            await until(lambda: any(e.ConditionName == "seizure_torque_high_high"
                                    and getattr(e, "AckedState/Id") for e in handler.events),
                        5.0, "the acknowledged event")
            with pytest.raises(ua.UaStatusCodeError):
                await condition.call_method(
                    ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge),
                    ua.Variant(b"not-an-event-id", ua.VariantType.ByteString),
                    ua.LocalizedText("again"))
            acked = await node("Alarms/seizure_torque_high_high/Acked").read_value()
            return {"found": found, "alarm": alarm, "result": result, "latency": arrived - posted,
                    "acked": acked}

    with opcua_server(runtime) as endpoint:
        seen = asyncio.run(session(endpoint))
    found = seen["found"]
    assert found["Torque/ActualValue"] == status["channels"]["screw_torque_nm"]["value"] == 100.0
    assert found["Speed/ActualValue"] == status["channels"]["screw_speed_rad_s"]["value"]
    assert found["ReactorPressure/ActualValue"] == \
        status["channels"]["reactor_pressure_pa"]["value"]
    assert found["Torque/ExpectedValue"] == pytest.approx(k * prediction["torque_nm"]["total"],
                                                          rel=1e-12)
    assert found["PlugPressure/Predicted"] == pytest.approx(prediction["peak_pressure_pa"],
                                                            rel=1e-12)
    assert found["Calibration/K"] == k
    assert found["Torque/LoadRatio"] == pytest.approx(100.0 / RATED_NM)
    alarm = seen["alarm"]
    assert alarm.Severity == SEVERITY["critical"]
    assert getattr(alarm, "ActiveState/Id") is True and getattr(alarm, "AckedState/Id") is False
    assert seen["acked"] is True and seen["latency"] < 5.0
    journal = client.get("/v1/alarms/journal", headers=reader,
                         params={"feeder_id": fid, "rule": "seizure_torque_high_high"}).json()
    acked, noted = journal[-2:]  # the REST action's entries: the acknowledgement, its comment
    assert (acked["event"], noted["event"], noted["message"]) == \
        ("acknowledged", "comment", "seen on the SCADA")
    assert acked["actor"] == noted["actor"] and acked["actor"].startswith("key:test#")
