"""The Modbus TCP map read by pymodbus's client from a running server: values computed from what
was posted, alarm bits after a seizure, the heartbeat, refused writes, and (when configured) the
acknowledge register doing the REST API's acknowledge."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pymodbus.client import ModbusTcpClient
from pymodbus.pdu import ExceptionResponse

from alarm_fixtures import UNIT_NM_PER_PA
from brokers import free_port, wait_for
from conftest import DRIVE_JSON
from service.alarms.rules import DEFAULT_RULES
from service.integrations.modbus import (
    BLOCK,
    DQ_BITS,
    PRIORITY_BITS,
    REGISTERS,
    RULE_BITS,
    UNIT_ID,
    serve_modbus,
)
from service.integrations.runner import run_until_stopped
from service.runtime import Runtime

RATED_NM = DRIVE_JSON["motor_rated_torque_nm"] * DRIVE_JSON["gear_ratio"] * \
    DRIVE_JSON["drive_efficiency"]
F32 = ModbusTcpClient.DATATYPE.FLOAT32


def test_the_map_is_one_block_of_sixteen_without_overlaps() -> None:
    taken = [r.offset + i for r in REGISTERS for i in range(2 if r.kind == "float32" else 1)]
    assert sorted(taken) == list(range(BLOCK)) and len(RULE_BITS) <= 16
    assert set(DEFAULT_RULES) <= set(RULE_BITS), "a new rule needs its bit in RULE_BITS"


@contextmanager
def modbus_server(runtime: Runtime, writable: bool = False) -> Iterator[ModbusTcpClient]:
    port = free_port()
    runtime.settings = runtime.settings.model_copy(update={
        "modbus_port": port, "modbus_writable": writable, "integrations_poll_s": 0.05})
    stop = threading.Event()
    thread = threading.Thread(target=run_until_stopped,
                              args=(lambda s: serve_modbus(runtime, s), stop), daemon=True)
    thread.start()
    client = ModbusTcpClient("127.0.0.1", port=port, timeout=3)
    wait_for(client.connect, 10.0, "the Modbus server")
    try:
        yield client
    finally:
        client.close()  # type: ignore[no-untyped-call]
        stop.set()
        thread.join(10)


def block(client: ModbusTcpClient, feeder_id: int, function: str = "input") -> list[int]:
    read = client.read_input_registers if function == "input" else client.read_holding_registers
    reply = read(BLOCK * (feeder_id - 1), count=BLOCK, device_id=UNIT_ID)
    assert not reply.isError(), reply
    return list(reply.registers)


def post_now(client: TestClient, headers: dict[str, str], fid: int,
             rows: list[tuple[str, float]]) -> None:
    now = datetime.now(UTC)
    r = client.post("/v1/readings", headers=headers, json={"readings": [
        {"feeder_id": fid, "time": (now - timedelta(seconds=len(rows) - i)).isoformat(),
         "channel": c, "value": v} for i, (c, v) in enumerate(rows)]})
    assert r.status_code == 200, r.text


def block_when(client: ModbusTcpClient, feeder_id: int,
               ready: Callable[[list[int]], bool]) -> list[int]:
    """The feeder's block once ``ready`` says so (5 s at most)."""
    wait_for(lambda: ready(block(client, feeder_id)), 5.0, "the registers")
    return block(client, feeder_id)


@pytest.fixture
def runtime(client: TestClient) -> Runtime:
    found: Runtime = client.app.state.plugwatch  # type: ignore[attr-defined]
    return found


def test_values_quality_and_heartbeat(client: TestClient, runtime: Runtime,
                                      ingester: dict[str, str], reader: dict[str, str],
                                      calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    post_now(client, ingester, fid, [("reactor_pressure_pa", 2.6e5), ("screw_torque_nm", 100.0)])
    prediction = client.get(f"/v1/feeders/{fid}/prediction", headers=reader).json()["result"]
    with modbus_server(runtime) as plc:
        regs = block_when(plc, fid, lambda r: r[12] == 0)
        assert regs == block(plc, fid, "holding") or regs[13] != block(plc, fid)[13]
        load = plc.convert_from_registers(regs[0:2], F32)
        assert load == pytest.approx(100.0 / RATED_NM, rel=1e-6)
        assert regs[6] == round(100.0 / RATED_NM * 1000)
        # the band and the inferred pressure as the alarm rules define them (test_metrics)
        k = calibrated["calibration"]["k"]
        expected = k * UNIT_NM_PER_PA * 2.6e5
        band = client.get(f"/v1/feeders/{fid}/band", headers=reader).json()
        high = expected * band["upper_ratio"]
        margin = plc.convert_from_registers(regs[2:4], F32)
        assert margin == pytest.approx(100.0 / high, rel=1e-6)
        assert regs[7] == min(round(100.0 / high * 1000), 0xFFFE)
        inferred = plc.convert_from_registers(regs[4:6], F32)
        peak = prediction["peak_pressure_pa"]
        assert inferred == pytest.approx(peak * 100.0 / expected, rel=1e-6)
        assert regs[8] == round(peak * 100.0 / expected / 1000)
        beat = regs[13]
        wait_for(lambda: block(plc, fid)[13] != beat, 5.0, "the heartbeat to move")
        # a feeder that does not exist: NaN, not-available, and the no-feeder quality bit
        empty = block(plc, fid + 1)
        assert empty[6] == 0xFFFF and empty[12] == 1 << DQ_BITS["no_feeder"]
        refused = plc.write_register(BLOCK * (fid - 1) + 15, 1, device_id=UNIT_ID)
        assert isinstance(refused, ExceptionResponse) and refused.exception_code == 1


def test_alarm_bits_and_acknowledge_register(client: TestClient, runtime: Runtime,
                                             ingester: dict[str, str], reader: dict[str, str],
                                             feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    post_now(client, ingester, fid, [("screw_torque_nm", 0.99 * RATED_NM)] * 1 +
             [("screw_torque_nm", 0.99 * RATED_NM + i) for i in range(1, 4)])
    rule = "seizure_torque_high_high"
    bit = 1 << RULE_BITS.index(rule)
    with modbus_server(runtime, writable=True) as plc:
        regs = block_when(plc, fid, lambda r: bool(r[9] & bit))
        assert regs[10] & bit
        assert regs[11] & (1 << PRIORITY_BITS["critical"])
        assert regs[11] & (1 << (PRIORITY_BITS["critical"] + 8))
        assert not plc.write_register(BLOCK * (fid - 1) + 15, bit, device_id=UNIT_ID).isError()
        wait_for(lambda: not block(plc, fid)[10] & bit, 5.0, "the acknowledgement")
        wrong = plc.write_register(BLOCK * (fid - 1) + 3, 1, device_id=UNIT_ID)
        assert isinstance(wrong, ExceptionResponse) and wrong.exception_code == 2
    journal = client.get("/v1/alarms/journal", headers=reader,
                         params={"feeder_id": fid, "rule": rule}).json()
    assert ("acknowledged", "modbus") in [(j["event"], j["actor"]) for j in journal][-2:]
