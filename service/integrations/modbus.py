"""A Modbus TCP server for the plant's PLC: per feeder a block of 16 registers with the load
ratio, the margin to seizure, the inferred plug pressure, alarm bits, a data-quality word and a
heartbeat, so the PLC can interlock or cut the feed without speaking JSON.

Holding (function 3) and input (function 4) registers read the same map. Every write is refused
(exception 01, illegal function) unless ``PLUGWATCH_MODBUS_WRITABLE`` is set; then the one
writable register of a block, ``ACK_REQUEST``, takes a bit mask of rules to acknowledge — the
same operator action, with the same journal entry, as the REST API's acknowledge.
The register map is in docs/integrations.md; :data:`REGISTERS` is its source.
"""

from __future__ import annotations

import asyncio
import logging
import math
import struct
from dataclasses import dataclass, field

from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from service.alarms import actions
from service.alarms.rules import DEFAULT_RULES
from service.errors import ServiceError
from service.integrations.live import FeederLive
from service.integrations.runner import LiveFeed, pause
from service.runtime import Runtime

log = logging.getLogger("plugwatch.integrations.modbus")

BLOCK = 16
"""Registers per feeder: feeder n's block starts at 16 × (n − 1)"""
MAX_FEEDERS = 65536 // BLOCK
"""The map spans the whole register space: feeder ids 1 … 4096"""
UNIT_ID = 1
"""Modbus unit (device) id the server answers as"""
NOT_AVAILABLE = 0xFFFF
"""A scaled register's value when its quantity is unknown"""

RULE_BITS: tuple[str, ...] = (
    "seizure_torque_high", "seizure_torque_high_high", "seizure_plug_pressure",
    "seizure_torque_above_model", "blowback_plug_loose", "blowback_torque_below_model",
    "blowback_blown_plug", "dq_flatline_screw_torque_nm", "dq_flatline_reactor_pressure_pa",
    "dq_stale_screw_torque_nm", "dq_stale_reactor_pressure_pa", "dq_alarms_not_evaluated",
)
"""Alarm bit i of the rule words is rule i: part of the PLC's contract, so a new rule takes the
next free bit and a retired rule's bit stays reserved"""
PRIORITY_BITS = {"low": 0, "medium": 1, "high": 2, "critical": 3}
"""Priority word: bit p = an active alarm of that priority; bit p + 8 = an unacknowledged one"""
STALE_S = DEFAULT_RULES["dq_stale_screw_torque_nm"].limit
"""A channel older than this is stale in the data-quality word [s]"""


@dataclass(frozen=True, slots=True)
class Register:
    offset: int
    name: str
    kind: str
    """float32 (2 registers, big-endian words), uint16, or bits"""
    scale: str
    unit: str
    description: str


REGISTERS: tuple[Register, ...] = (
    Register(0, "load_ratio", "float32", "1", "-", "Measured / rated screw torque"),
    Register(2, "seizure_margin", "float32", "1", "-",
             "Measured torque / top of the calibrated band (1 = at the band's edge)"),
    Register(4, "inferred_plug_pressure", "float32", "1", "Pa",
             "Torque-inferred peak plug pressure"),
    Register(6, "load_ratio_x1000", "uint16", "× 1000", "-", "Load ratio, 0.001 steps"),
    Register(7, "seizure_margin_x1000", "uint16", "× 1000", "-", "Seizure margin, 0.001 steps"),
    Register(8, "inferred_plug_pressure_kpa", "uint16", "÷ 1000", "kPa",
             "Inferred plug pressure, 1 kPa steps"),
    Register(9, "alarms_active", "bits", "", "", "Bit i: rule i's alarm is active"),
    Register(10, "alarms_unacknowledged", "bits", "", "", "Bit i: rule i's alarm awaits "
             "acknowledgement"),
    Register(11, "priorities", "bits", "", "", "Bits 0-3: an active low / medium / high / "
             "critical alarm; bits 8-11: an unacknowledged one"),
    Register(12, "data_quality", "bits", "", "", "0 = good; the bits of DQ_BITS say what is "
             "missing"),
    Register(13, "heartbeat", "uint16", "1", "-", "+1 every refresh (wraps at 65535)"),
    Register(14, "reserved", "uint16", "", "", "0"),
    Register(15, "ack_request", "bits", "", "", "Write a rule mask to acknowledge those alarms "
             "(only with PLUGWATCH_MODBUS_WRITABLE); reads 0"),
)
ACK_REQUEST = 15
DQ_BITS: dict[str, int] = {
    "torque_missing": 0, "torque_stale": 1, "pressure_missing": 2, "pressure_stale": 3,
    "no_calibration": 4, "no_model": 5, "no_feeder": 15,
}
"""Data-quality word: bit → what is wrong (0 = all good)"""


def float_words(value: float | None) -> list[int]:
    """IEEE 754 single, high word first; NaN when unknown."""
    high, low = struct.unpack(">HH", struct.pack(">f", math.nan if value is None else value))
    return [high, low]


def scaled(value: float | None, factor: float) -> int:
    if value is None or not math.isfinite(value):
        return NOT_AVAILABLE
    return max(0, min(NOT_AVAILABLE - 1, round(value * factor)))


def data_quality(f: FeederLive) -> int:
    word = 0
    for channel, name in (("screw_torque_nm", "torque"), ("reactor_pressure_pa", "pressure")):
        point = f.channels.get(channel)
        if point is None:
            word |= 1 << DQ_BITS[f"{name}_missing"]
        elif point.age_s > STALE_S:
            word |= 1 << DQ_BITS[f"{name}_stale"]
    if f.calibration_k is None:
        word |= 1 << DQ_BITS["no_calibration"]
    if f.predicted_plug_pressure_pa is None and f.value("reactor_pressure_pa") is not None:
        word |= 1 << DQ_BITS["no_model"]
    return word


def alarm_words(f: FeederLive) -> tuple[int, int, int]:
    active = unacked = priorities = 0
    for alarm in f.alarms:
        bit = RULE_BITS.index(alarm.rule) if alarm.rule in RULE_BITS else None
        level = PRIORITY_BITS.get(alarm.priority, 0)
        if alarm.active:
            active |= (1 << bit) if bit is not None else 0
            priorities |= 1 << level
        if not alarm.acked:
            unacked |= (1 << bit) if bit is not None else 0
            priorities |= 1 << (level + 8)
    return active, unacked, priorities


def feeder_block(f: FeederLive, heartbeat: int) -> list[int]:
    """The 16 registers of one feeder."""
    return [*float_words(f.load_ratio), *float_words(f.seizure_margin),
            *float_words(f.inferred_plug_pressure_pa), scaled(f.load_ratio, 1000),
            scaled(f.seizure_margin, 1000), scaled(f.inferred_plug_pressure_pa, 1e-3),
            *alarm_words(f), data_quality(f), heartbeat & 0xFFFF, 0, 0]


EMPTY_BLOCK = [*float_words(None) * 3, NOT_AVAILABLE, NOT_AVAILABLE, NOT_AVAILABLE, 0, 0, 0,
               1 << DQ_BITS["no_feeder"], 0, 0, 0]


@dataclass
class RegisterImage:
    """The whole map, rebuilt from the live state at every refresh."""

    size: int
    registers: list[int] = field(default_factory=list)
    heartbeat: int = 0

    def refresh(self, states: list[FeederLive]) -> None:
        self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        image = [0] * self.size
        for start in range(0, self.size, BLOCK):
            image[start:start + BLOCK] = EMPTY_BLOCK
            image[start + 13] = self.heartbeat
        for f in states:
            start = BLOCK * (f.feeder_id - 1)
            if 0 <= start < self.size:
                image[start:start + BLOCK] = feeder_block(f, self.heartbeat)
        self.registers = image


class ModbusMap:
    """The server's view: answers reads from the image, refuses or carries out writes."""

    def __init__(self, runtime: Runtime, feeders: int) -> None:
        self.runtime = runtime
        self.image = RegisterImage(BLOCK * feeders)
        self.image.refresh([])
        self.writable = runtime.settings.modbus_writable

    async def action(self, function_code: int, start_address: int, address: int, count: int,
                     registers: list[int], values: list[int] | list[bool] | None
                     ) -> ExcCodes | None:
        """pymodbus calls this on every access: fill the registers read, vet the writes."""
        if values is not None:
            return await self._write(address, [int(v) for v in values])
        first = address - start_address
        registers[first:first + count] = self.image.registers[address:address + count]
        return None

    async def _write(self, address: int, values: list[int]) -> ExcCodes | None:
        if not self.writable:
            return ExcCodes.ILLEGAL_FUNCTION
        if len(values) != 1 or address % BLOCK != ACK_REQUEST:
            return ExcCodes.ILLEGAL_ADDRESS
        feeder_id = address // BLOCK + 1
        await asyncio.to_thread(self.acknowledge, feeder_id, values[0])
        values[0] = 0  # the request register always reads 0
        return None

    def acknowledge(self, feeder_id: int, mask: int) -> list[str]:
        """Acknowledge the alarms of ``mask``'s rules that await it (the REST action)."""
        done = []
        for bit, rule in enumerate(RULE_BITS):
            if not mask & (1 << bit):
                continue
            with self.runtime.sessions() as session:
                try:
                    actions.acknowledge(session, feeder_id, rule, "modbus",
                                        "acknowledged from Modbus")
                except ServiceError as error:  # not unacknowledged, unknown feeder: no-op
                    log.info("modbus acknowledge %s/%s: %s", feeder_id, rule, error)
                    continue
                session.commit()
                done.append(rule)
        return done


async def serve_modbus(runtime: Runtime, stopped: asyncio.Event) -> None:
    """The Modbus TCP server on ``PLUGWATCH_MODBUS_HOST:PORT`` until ``stopped``."""
    settings = runtime.settings
    feed = LiveFeed(runtime)
    registers = ModbusMap(runtime, MAX_FEEDERS)
    device = SimDevice(id=UNIT_ID, simdata=[SimData(0, count=registers.image.size,
                                                    datatype=DataType.REGISTERS)],
                       action=registers.action)
    server = ModbusTcpServer(device, address=(settings.modbus_host, settings.modbus_port))
    await server.serve_forever(background=True)
    log.info("Modbus TCP on %s:%d", settings.modbus_host, settings.modbus_port)
    try:
        while True:
            registers.image.refresh(await asyncio.to_thread(feed.states))
            if await pause(stopped, settings.integrations_poll_s):
                break
    finally:
        await server.shutdown()  # type: ignore[no-untyped-call]

