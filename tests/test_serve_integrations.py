"""`plugwatch serve` with the integrations: its start-up lines say which are on and where, and
the servers it starts answer their real clients; with the defaults all but metrics are off."""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import time
from pathlib import Path

import aiomqtt
import httpx
from asyncua import Client
from prometheus_client.parser import text_string_to_metric_families
from pymodbus.client import ModbusTcpClient

from brokers import answers, free_port, publish, require_shared_broker, unique, wait_for
from service.integrations.startup import startup_lines
from service.settings import Settings
from test_serve import EXE, env_for


def test_defaults_turn_every_server_off() -> None:
    lines = startup_lines(Settings(), "http://127.0.0.1:8000")
    assert lines[0].startswith("integration metrics: on at http://127.0.0.1:8000/metrics")
    assert [line.split(":")[0] for line in lines[1:]] == [
        "integration opcua", "integration modbus", "integration mqtt publisher"]
    assert all("off; turn on with PLUGWATCH_" in line for line in lines[1:])


def test_serve_runs_every_integration_it_announces(tmp_path: Path) -> None:
    require_shared_broker()
    http, opc, modbus, prefix = free_port(), free_port(), free_port(), unique("pwserve")
    env = {**env_for(tmp_path), "PLUGWATCH_OPCUA_ENABLED": "true",
           "PLUGWATCH_OPCUA_ENDPOINT": f"opc.tcp://127.0.0.1:{opc}/plugwatch/",
           "PLUGWATCH_MODBUS_ENABLED": "true", "PLUGWATCH_MODBUS_PORT": str(modbus),
           "PLUGWATCH_MQTT_PUBLISH_ENABLED": "true", "PLUGWATCH_MQTT_TOPIC_PREFIX": prefix}
    subprocess.run([EXE, "db", "upgrade"], env=env, check=True, capture_output=True, timeout=60)
    proc = subprocess.Popen([EXE, "serve", "--demo", "--port", str(http)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        lines: list[str] = []
        deadline = time.monotonic() + 60
        while not any(line.startswith("integration mqtt") for line in lines):
            assert time.monotonic() < deadline, lines
            lines.append(proc.stdout.readline().strip())
        key = next(m.group(1) for line in lines
                   if (m := re.search(r"admin API key \(shown once\): (\S+)", line)))
        announced = {line.split(":")[0]: line for line in lines if line.startswith("integ")}
        assert f"on at opc.tcp://127.0.0.1:{opc}/plugwatch/" in announced["integration opcua"]
        assert f"on at tcp://127.0.0.1:{modbus} unit 1 (read-only)" in \
            announced["integration modbus"]
        assert f"{prefix}/feeders/<id>/state" in announced["integration mqtt publisher"]

        plc = ModbusTcpClient("127.0.0.1", port=modbus, timeout=3)
        wait_for(plc.connect, 30.0, "the Modbus server")
        first = plc.read_input_registers(13, count=1, device_id=1).registers[0]
        wait_for(lambda: plc.read_input_registers(13, count=1, device_id=1).registers[0]
                 != first, 10.0, "the heartbeat")
        plc.close()  # type: ignore[no-untyped-call]

        async def opcua_feeders() -> list[str]:
            client = Client(f"opc.tcp://127.0.0.1:{opc}/plugwatch/", timeout=10)
            client.set_user("serve test")
            client.set_password(key)
            async with client:
                idx = await client.get_namespace_index("urn:plugwatch:feeders")
                folder = await client.nodes.objects.get_child([f"{idx}:PlugWatch",
                                                               f"{idx}:Feeders"])
                return [(await c.read_browse_name()).Name for c in await folder.get_children()]

        wait_for(lambda: answers("127.0.0.1", opc), 30.0, "the OPC UA server")
        feeders = httpx.get(f"http://127.0.0.1:{http}/v1/feeders",
                            headers={"Authorization": f"Bearer {key}"}).json()
        assert asyncio.run(opcua_feeders()) == [f["name"] for f in feeders]

        async def retained_state() -> dict[str, object]:
            async with aiomqtt.Client("127.0.0.1", 1883, identifier=unique("pw-serve")) as sub:
                await sub.subscribe(f"{prefix}/feeders/{feeders[0]['id']}/state", qos=1)
                message = await asyncio.wait_for(anext(sub.messages), 20.0)
                state: dict[str, object] = json.loads(bytes(message.payload))
                return state

        assert asyncio.run(retained_state())["name"] == feeders[0]["name"]
        scrape = httpx.get(f"http://127.0.0.1:{http}/metrics",
                           headers={"Authorization": f"Bearer {key}"}).text
        names = {f.name for f in text_string_to_metric_families(scrape)}
        assert "plugwatch_screw_torque_newton_meters" in names
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        publish([(f"{prefix}/status", b"")] + [(f"{prefix}/feeders/{f}/state", b"")
                                                for f in (1, 2)], retain=True)
