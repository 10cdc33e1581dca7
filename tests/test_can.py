"""The CAN adapter: the shipped DBC, decoding by hand-built bytes, bad traffic counted, a real
python-can ``virtual`` bus round trip with reconnects, and ``udp_multicast`` between processes
inside a network namespace the test makes (with python-can's own ``can.logger`` recording)."""

from __future__ import annotations

import json
import logging
import math
import os
import random
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from uuid import uuid4

import can
import pytest

from adapters import (
    AdapterConfigError,
    AdapterOptions,
    AdapterPolicy,
    Reading,
    TransportError,
    adapter_class,
)
from adapters.can import (
    DEFAULT_DBC,
    DEMO_SIGNALS,
    CanAdapter,
    CanConfig,
    Decoder,
    load_dbc,
)
from adapters.replay import ReplayAdapter

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
T0 = datetime(2026, 3, 1, 12, 0, 0, 250_001, tzinfo=UTC).timestamp()
EEC1_ID = 0x0CF00400
EEC1_SIGNALS = {"EEC1.ActualEngPercentTorque": {"channel": "motor_torque_pct"}}
DB = load_dbc(DEFAULT_DBC)
FAST = AdapterOptions(flush_interval_s=0.01, receive_timeout_s=0.02, backoff_s=(0.01,))


class ListSink(list[Reading]):
    """A sink that keeps every reading in order."""

    def __call__(self, readings: Sequence[Reading]) -> None:
        self.extend(readings)


def config(**overrides: Any) -> dict[str, Any]:
    return {"feeder_id": 7, "interface": "virtual", "channel": f"pw-{uuid4().hex}",
            "signals": DEMO_SIGNALS, **overrides}


def frame(frame_id: int, data: bytes, ts: float = T0, **kwargs: Any) -> can.Message:
    return can.Message(timestamp=ts, arbitration_id=frame_id, data=data,
                       is_extended_id=frame_id > 0x7FF, **kwargs)


def tpdo1(torque: int = 156, velocity: int = 1194, ts: float = T0) -> can.Message:
    return frame(0x181, struct.pack("<Hhi", 0x0627, torque, velocity), ts)


def tpdo2(current: int = 550, ts: float = T0) -> can.Message:
    return frame(0x281, struct.pack("<hI", current, 560_000), ts)


def pressure(frame_id: int, raw: int, status: int = 0, ts: float = T0) -> can.Message:
    return frame(frame_id, struct.pack("<ihBB", raw, 600, status, 1), ts)


def physical(message: str, signal: str, raw: int) -> float:
    """What the DBC makes of a raw value, then the demo mapping's scale and offset."""
    dbc = DB.get_message_by_name(message).get_signal_by_name(signal)
    mapping = {**DEMO_SIGNALS, **EEC1_SIGNALS}[f"{message}.{signal}"]
    return float((raw * dbc.scale + dbc.offset) * mapping.get("scale", 1.0)
                 + mapping.get("offset", 0.0))


def decoder(**overrides: Any) -> Decoder:
    return Decoder(CanConfig.from_dict(config(**overrides)))


def until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


@contextmanager
def running(adapter: CanAdapter) -> Iterator[CanAdapter]:
    stop = threading.Event()
    thread = threading.Thread(target=adapter.run, args=(stop,))
    thread.start()
    try:
        until(lambda: adapter.bus is not None)
        yield adapter
    finally:
        stop.set()
        thread.join(5)


# -------------------------------------------------------------------------------- DBC


def test_dbc_loads_strictly_with_the_drive_transducers_and_eec1() -> None:
    ids = {m.name: (m.frame_id, m.is_extended_frame, m.length) for m in DB.messages}
    assert ids == {"DRIVE_TPDO1": (0x181, False, 8), "DRIVE_TPDO2": (0x281, False, 6),
                   "PT_REACTOR": (0x3A1, False, 8), "PT_PLUG": (0x3A2, False, 8),
                   "EEC1": (EEC1_ID, True, 8)}
    assert (EEC1_ID >> 8) & 0x3FFFF == 61444  # PGN, source address 0x00
    torque = DB.get_message_by_name("EEC1").get_signal_by_name("ActualEngPercentTorque")
    assert (torque.offset, torque.minimum, torque.maximum) == (-125, -125, 125)


def test_registry_finds_the_adapter() -> None:
    assert adapter_class("can") is CanAdapter
    assert adapter_class("replay") is ReplayAdapter


# ------------------------------------------------------------------------------ config


@pytest.mark.parametrize(("overrides", "field"), [
    ({"signals": {"DRIVE_TPDO1.TorqueActual": {"channel": "torque"}}}, "signals"),
    ({"signals": {"DRIVE_TPDO1.TorqueActual": {"channel": "motor_torque_pct",
                                                "scale": math.inf}}}, "scale"),
    ({"interface": "kvaser"}, "interface"),
    ({"feeder_id": 0}, "feeder_id"),
    ({"colour": "red"}, "colour"),
    ({"signals": {}}, "signals"),
    ({"interface": "udp_multicast", "channel": "ff15::1"}, "IPv4"),
    ({"interface": "udp_multicast", "channel": "10.0.0.1"}, "IPv4"),
])
def test_bad_config_names_the_field(overrides: dict[str, Any], field: str) -> None:
    with pytest.raises(AdapterConfigError, match=field):
        CanConfig.from_dict(config(**overrides))


@pytest.mark.parametrize("key", ["DRIVE_TPDO9.TorqueActual", "DRIVE_TPDO1.Torque"])
def test_a_signal_not_in_the_dbc_is_a_config_error(key: str) -> None:
    with pytest.raises(AdapterConfigError, match=key):
        decoder(signals={key: {"channel": "motor_torque_pct"}})


def test_filters_go_to_the_bus_only_where_the_kernel_filters() -> None:
    socketcan = CanConfig.from_dict(config(interface="socketcan", channel="can0"))
    filters = Decoder(socketcan).filters()
    assert {(f["can_id"], f["can_mask"], f["extended"]) for f in filters} == {
        (0x181, 0x7FF, False), (0x281, 0x7FF, False), (0x3A1, 0x7FF, False),
        (0x3A2, 0x7FF, False)}
    assert socketcan.bus_kwargs(filters)["can_filters"] == filters
    assert "can_filters" not in CanConfig.from_dict(config()).bus_kwargs(filters)
    eec1 = Decoder(CanConfig.from_dict(config(signals=EEC1_SIGNALS))).filters()
    assert eec1 == [{"can_id": EEC1_ID, "can_mask": 0x1FFFFFFF, "extended": True}]


def test_udp_multicast_defaults_to_the_ipv4_group() -> None:
    assert CanConfig.from_dict(config(interface="udp_multicast",
                                      channel=None)).resolved_channel == "239.74.163.2"


# ----------------------------------------------------------------------------- decoding


@pytest.mark.parametrize(("msg", "message", "signal", "raw", "channel"), [
    (tpdo1(torque=-1234), "DRIVE_TPDO1", "TorqueActual", -1234, "motor_torque_pct"),
    (tpdo1(velocity=1194), "DRIVE_TPDO1", "VelocityActual", 1194, "screw_speed_rad_s"),
    (tpdo2(current=550), "DRIVE_TPDO2", "CurrentActual", 550, "motor_current_a"),
    (pressure(0x3A1, 27_300), "PT_REACTOR", "Pressure", 27_300, "reactor_pressure_pa"),
    (pressure(0x3A2, 236_017), "PT_PLUG", "Pressure", 236_017, "plug_pressure_pa"),
    (frame(EEC1_ID, bytes([0xF1, 0x7D, 0x8C, 0x40, 0x2E, 0x00, 0xF0, 0x7D])), "EEC1",
     "ActualEngPercentTorque", 0x8C, "motor_torque_pct"),
])
def test_each_mapped_signal_decodes_from_raw_bytes(msg: can.Message, message: str,
                                                   signal: str, raw: int,
                                                   channel: str) -> None:
    d = decoder(signals={**DEMO_SIGNALS, **EEC1_SIGNALS})
    readings = {r.channel: r for r in d.decode(msg)}
    reading = readings[channel]
    assert reading.value == pytest.approx(physical(message, signal, raw), rel=1e-12)
    assert (reading.feeder_id, reading.source) == (7, "can")
    assert reading.time == datetime(2026, 3, 1, 12, 0, 0, 250_001, tzinfo=UTC)


def test_the_demo_scaling_is_what_the_drive_means() -> None:
    readings = {r.channel: r.value for r in decoder().decode(tpdo1(156, 1194))}
    assert readings["motor_torque_pct"] == pytest.approx(15.6)  # 156 ‰ of rated torque
    assert readings["screw_speed_rad_s"] == pytest.approx(1194 / 25 * 2 * math.pi / 60)
    [current] = decoder().decode(tpdo2(500))
    assert current.value == pytest.approx(14.0)  # half of the 28 A rated current
    [reactor] = decoder().decode(pressure(0x3A1, 27_300))
    assert reactor.value == pytest.approx(273e3)


def test_screw_torque_can_be_mapped_directly_with_the_rated_torque_in_the_scale() -> None:
    per_permille_nm = 95.0 * 25 * 0.92 / 1000
    d = decoder(signals={"DRIVE_TPDO1.TorqueActual": {"channel": "screw_torque_nm",
                                                      "scale": per_permille_nm}})
    [reading] = d.decode(tpdo1(torque=156))
    assert reading.channel == "screw_torque_nm"
    assert reading.value == pytest.approx(156 * per_permille_nm)


@pytest.mark.parametrize(("msg", "counter", "readings"), [
    (frame(0x123, bytes(8)), "unknown_id", 0),
    (frame(0x0CF00300, bytes(8)), "unknown_id", 0),
    (frame(EEC1_ID, bytes(8)), "unmapped_id", 0),
    (frame(0x181, bytes(6)), "wrong_dlc", 0),
    (frame(0x3A1, bytes(4)), "wrong_dlc", 0),
    (frame(0x181, b"", is_remote_frame=True, dlc=8), "remote_frames", 0),
    (frame(0x004, bytes([0, 0x01, 0, 0, 0, 0, 0, 0]), is_error_frame=True), "error_frames", 0),
    (tpdo1(torque=32_767), "out_of_range", 1),
    (tpdo1(velocity=-(2**31)), "out_of_range", 1),
    (tpdo2(current=-20), "out_of_channel_range", 0),
    (pressure(0x3A1, 27_300, status=3), "sensor_status", 0),
    (pressure(0x3A1, 27_300, ts=0.0), "bad_timestamp", 0),
    (pressure(0x3A1, 27_300, ts=math.nan), "bad_timestamp", 0),
])
def test_bad_traffic_is_counted_never_fatal(msg: can.Message, counter: str,
                                            readings: int) -> None:
    d = decoder()
    assert len(d.decode(msg)) == readings
    bad = {k: v for k, v in d.counters.items() if k not in {"frames", "readings_decoded"}
           and not k.startswith("error_frame:")}
    assert bad == {counter: 1}
    assert d.counters["frames"] == 1


def test_not_available_in_j1939_is_out_of_range() -> None:
    d = decoder(signals=EEC1_SIGNALS)
    for raw in (0xFE, 0xFF):  # error, not available: 129 %, 130 %
        assert d.decode(frame(EEC1_ID, bytes([0, 0, raw, 0, 0, 0, 0, 0]))) == []
    assert d.counters["out_of_range"] == 2


def test_error_frames_are_counted_by_class() -> None:
    d = decoder()
    bus_off = frame(0x040, bytes(8), is_error_frame=True)
    d.decode(bus_off)
    d.decode(frame(0x004 | 0x080, bytes(8), is_error_frame=True))
    assert d.is_bus_off(bus_off)
    assert d.counters["error_frames"] == 2
    assert (d.counters["error_frame:bus_off"], d.counters["error_frame:controller"],
            d.counters["error_frame:bus_error"]) == (1, 1, 1)


def test_bad_traffic_is_logged_without_flooding(caplog: pytest.LogCaptureFixture) -> None:
    d = decoder()
    with caplog.at_level("WARNING", logger="plugwatch.adapters.can"):
        for _ in range(250):
            d.decode(frame(0x123, bytes(8)))
    assert [r.getMessage().split(":")[1] for r in caplog.records] == [
        " unknown_id #1", " unknown_id #10", " unknown_id #100"]


# --------------------------------------------------------------------------- virtual bus


def test_virtual_bus_round_trip_with_bad_traffic_in_between() -> None:
    got = ListSink()
    cfg = config()
    sent = [tpdo1(ts=T0), frame(0x123, bytes(8), ts=T0 + 0.001), tpdo2(ts=T0 + 0.002),
            frame(0x181, bytes(3), ts=T0 + 0.003), pressure(0x3A1, 27_300, ts=T0 + 0.004),
            frame(0x004, bytes(8), ts=T0 + 0.005, is_error_frame=True),
            pressure(0x3A2, 236_000, ts=T0 + 0.006)]
    adapter = CanAdapter(got, FAST, config=cfg)
    with running(adapter), can.Bus(interface="virtual", channel=cfg["channel"],
                                   preserve_timestamps=True) as sender:
        for msg in sent:
            sender.send(msg)
        until(lambda: adapter.counters["emitted"] == 5)
    expected = [r for msg in sent for r in decoder().decode(msg)]
    assert [(r.channel, r.value, r.time) for r in got] == [
        (r.channel, r.value, r.time) for r in expected]
    assert {r.source for r in got} == {"can"}
    c = adapter.counters
    assert (c["frames"], c["unknown_id"], c["wrong_dlc"], c["error_frames"]) == (7, 1, 1, 1)
    assert c["reconnects"] == 0
    assert adapter.decoder.counters is c  # one Counter: the feeder status shows it


def test_bus_off_reconnects_and_traffic_resumes() -> None:
    got = ListSink()
    cfg = config()
    adapter = CanAdapter(got, FAST, config=cfg)
    with running(adapter), can.Bus(interface="virtual", channel=cfg["channel"]) as sender:
        first = adapter.bus
        sender.send(tpdo2())
        sender.send(frame(0x040, bytes(8), is_error_frame=True))
        until(lambda: adapter.bus is not None and adapter.bus is not first)
        sender.send(pressure(0x3A1, 27_300))
        until(lambda: adapter.counters["emitted"] == 2)
    assert [r.channel for r in got] == ["motor_current_a", "reactor_pressure_pa"]
    assert adapter.counters["error_frame:bus_off"] == 1
    assert adapter.counters["reconnects"] == 1


class FlakyCanAdapter(CanAdapter):
    """A CAN adapter whose first two opens fail, as a bus that is not up yet."""

    failures = 2

    def open(self) -> None:
        if self.failures:
            self.failures -= 1
            raise TransportError("can: interface not up yet")
        super().open()


def test_open_failures_reconnect_with_back_off() -> None:
    got = ListSink()
    cfg = config()
    adapter = FlakyCanAdapter(got, FAST, config=cfg)
    with running(adapter), can.Bus(interface="virtual", channel=cfg["channel"]) as sender:
        sender.send(tpdo1())
        until(lambda: adapter.counters["emitted"] == 2)
    assert adapter.counters["reconnects"] == 2
    assert adapter.counters["last_error:TransportError"] == 1


def test_transport_failures_raise_transport_error() -> None:
    adapter = CanAdapter(ListSink(), config=config(interface="socketcan", channel="pwnone0"))
    with pytest.raises(TransportError, match="cannot open socketcan pwnone0"):
        adapter.open()
    adapter = CanAdapter(ListSink(), config=config())
    adapter.open()
    assert adapter.bus is not None
    adapter.bus.shutdown()  # the bus is gone under the adapter
    with pytest.raises(TransportError, match="receive failed"):
        adapter.receive(0.01)
    adapter.close()
    with pytest.raises(TransportError, match="not open"):
        adapter.receive(0.01)


def test_hardware_filters_are_valid_python_can_filters() -> None:
    got = ListSink()
    cfg = config(hardware_filters=True)  # virtual applies them in Python
    adapter = CanAdapter(got, FAST, config=cfg)
    with running(adapter), can.Bus(interface="virtual", channel=cfg["channel"]) as sender:
        sender.send(frame(0x123, bytes(8)))
        sender.send(tpdo2())
        until(lambda: adapter.counters["emitted"] == 1)
    assert adapter.counters["unknown_id"] == 0
    assert adapter.counters["frames"] == 1


# ------------------------------------------------------------- udp_multicast, namespace

GROUP = "239.74.163.2"
RECEIVER = """
import json, sys, threading
from adapters.base import AdapterOptions
from adapters.can import CanAdapter

class Announcing(CanAdapter):
    def open(self):
        super().open()
        print("ready", flush=True)

def sink(readings):
    for r in readings:
        print(json.dumps([r.channel, r.value, r.time.timestamp()]), flush=True)

options = AdapterOptions(flush_interval_s=0.01, backoff_s=(0.05,))
adapter = Announcing(sink, options, config=json.loads(sys.argv[1]))
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
adapter.run(stop)
print("counters " + json.dumps(adapter.counters), flush=True)
"""
PROBE = """
import json, sys
from adapters.can import CanAdapter
CanAdapter(print, config=json.loads(sys.argv[1])).open()
"""
SENDER = """
import json, sys, time, can
bus = can.Bus(interface="udp_multicast", channel=sys.argv[2])
for frame_id, data in json.loads(sys.argv[1]):
    bus.send(can.Message(arbitration_id=frame_id, data=bytes.fromhex(data),
                         is_extended_id=False))
    time.sleep(0.002)
bus.shutdown()
"""


CAN_LOGGER = """
import runpy, signal
# Ctrl-C must stop it even when the suite was started with SIGINT ignored (a background job
# of a non-interactive shell): Python then installs no KeyboardInterrupt handler of its own
signal.signal(signal.SIGINT, signal.default_int_handler)
runpy.run_module("can.logger", run_name="__main__", alter_sys=True)
"""
"""python-can's own ``python -m can.logger``, its arguments after ``-c``"""


class Proc:
    """A process in the namespace whose stdout lines are collected as they come."""

    def __init__(self, ns: str, argv: list[str], errors: Path, *, stdin: bool = False) -> None:
        self.errors = errors
        with errors.open("w") as stderr:
            self.popen = subprocess.Popen(
                ["ip", "netns", "exec", ns, *argv], cwd=REPO, env=ENV, text=True,
                stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=stderr)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, prefix: str, timeout_s: float = 20.0) -> None:
        until(lambda: any(line.startswith(prefix) for line in self.lines)
              or self.popen.poll() is not None, timeout_s)
        assert any(line.startswith(prefix) for line in self.lines), self.errors.read_text()

    def finish(self, timeout_s: float = 20.0) -> None:
        self.popen.wait(timeout_s)
        self._reader.join(timeout_s)

    def interrupt(self, timeout_s: float = 20.0) -> None:
        """Ctrl-C, as an operator stops ``can.logger``; it must have exited by ``timeout_s``."""
        self.popen.send_signal(signal.SIGINT)
        try:
            self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running {timeout_s:g} s after SIGINT: {self.errors.read_text()}")
        self._reader.join(timeout_s)

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(5)
        self._reader.join(5)


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@contextmanager
def namespace() -> Iterator[str]:
    name = f"pwcan-{os.getpid()}-{uuid4().hex[:6]}"
    ip("netns", "add", name)  # needs root; every PlugWatch machine and CI runs as root
    try:
        ip("netns", "exec", name, "ip", "link", "set", "lo", "up")
        yield name
    finally:
        ip("netns", "del", name)


def test_udp_multicast_between_processes_in_a_network_namespace(tmp_path: Path) -> None:
    cfg = json.dumps(config(interface="udp_multicast", channel=GROUP))
    traffic = [tpdo1(torque=100 + i, velocity=1000 + i) if i % 2 else tpdo2(400 + i)
               for i in range(40)]
    frames = json.dumps([[m.arbitration_id, m.data.hex()] for m in traffic])
    log_file = tmp_path / "recorded.log"
    with namespace() as ns:
        probe = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", PROBE, cfg],
                               cwd=REPO, env=ENV, capture_output=True, text=True, timeout=60)
        assert probe.returncode != 0 and "TransportError" in probe.stderr  # no multicast yet

        ip("netns", "exec", ns, "ip", "link", "set", "lo", "multicast", "on")
        ip("netns", "exec", ns, "ip", "route", "add", "224.0.0.0/4", "dev", "lo")
        receiver = Proc(ns, [sys.executable, "-c", RECEIVER, cfg], tmp_path / "receiver.err",
                        stdin=True)
        logger = Proc(ns, [sys.executable, "-u", "-c", CAN_LOGGER, "-i", "udp_multicast",
                           "-c", GROUP, "-f", str(log_file)], tmp_path / "logger.err")
        try:
            receiver.wait_for("ready")
            logger.wait_for("Can Logger")
            sender = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", SENDER,
                                     frames, GROUP], cwd=REPO, env=ENV, capture_output=True,
                                    text=True, timeout=60)
            assert sender.returncode == 0, sender.stderr
            until(lambda: len(receiver.lines) > 60, 20)  # "ready" + 60 readings
            assert receiver.popen.stdin is not None
            receiver.popen.stdin.close()
            receiver.finish()
            logger.interrupt()
        finally:
            receiver.kill()
            logger.kill()

    live = [json.loads(line) for line in receiver.lines[1:-1]]
    counters = json.loads(receiver.lines[-1].removeprefix("counters "))
    expected = [r for msg in traffic for r in decoder().decode(msg)]
    assert [(c, v) for c, v, _ in live] == [(r.channel, r.value) for r in expected]
    assert counters["frames"] == 40 and counters["emitted"] == 60
    assert all(abs(t - time.time()) < 120 for _, _, t in live)

    # python-can's own can.logger recorded the same traffic; each receiver stamps its own
    # receive time, so the times agree to the scheduling jitter, not to the microsecond
    replayed = ListSink()
    ReplayAdapter(replayed, path=log_file, can_config=json.loads(cfg), speed=0).run()
    assert [(r.channel, r.value) for r in replayed] == [(c, v) for c, v, _ in live]
    assert all(abs(r.time.timestamp() - t) < 0.05 for r, (_, _, t) in zip(replayed, live,
                                                                            strict=True))
    assert {r.source for r in replayed} == {"replay"}


# --------------------------------------------------------------- the fast decoding path

EVERY_SIGNAL = {f"{m.name}.{s.name}": {"channel": "plug_pressure_pa"}
                for m in DB.messages for s in m.signals}
"""Every signal of the shipped DBC, unscaled, on the channel with the widest range"""


def random_frames(count: int, seed: int, ts: float = T0) -> list[can.Message]:
    """Frames of every DBC message: most encoded from values inside the DBC's ranges, some
    random bytes (out of range, bad status), some of the wrong length, and unmapped IDs."""
    rng = random.Random(seed)
    out = []
    for i in range(count):
        message = rng.choice(DB.messages)
        kind = rng.random()
        if kind < 0.6:
            values = {s.name: rng.uniform(float(s.minimum or 0), float(s.maximum or 0))
                      for s in message.signals}
            data = bytes(message.encode(values, strict=False))
        elif kind < 0.85:
            data = rng.randbytes(message.length)
        elif kind < 0.9:
            data = rng.randbytes(rng.choice([0, 3, 7]))
        else:
            out.append(frame(rng.choice([0x123, 0x701, 0x18FEF100]), rng.randbytes(8),
                             ts + i / 8000))
            continue
        out.append(frame(message.frame_id, data, ts + i / 8000))
    return out


Decoded = tuple[list[Reading], Counter[str]]


def decode_both(signals: dict[str, Any], msgs: Sequence[can.Message],
                policy: AdapterPolicy | None = None, **extra: Any) -> tuple[Decoded, Decoded]:
    """``decode_all`` with precomputed layouts, and ``decode`` frame by frame by cantools."""
    cfg = CanConfig.from_dict(config(signals=signals, **extra), policy or AdapterPolicy())
    fast, reference = Decoder(cfg), Decoder(cfg, layouts=False)
    return ((fast.decode_all(msgs), fast.counters),
            ([r for m in msgs for r in reference.decode(m)], reference.counters))


@pytest.mark.parametrize("signals", [EVERY_SIGNAL, DEMO_SIGNALS, EEC1_SIGNALS],
                         ids=["every signal", "demo", "eec1"])
def test_fast_decoding_equals_cantools_on_every_mapped_message(signals: dict[str, Any]) -> None:
    msgs = random_frames(4000, seed=len(signals))
    (got, counters), (want, reference) = decode_both(signals, msgs)
    assert got == want  # values to the bit, times, channels, order
    assert len(want) > len(msgs) // 10
    assert counters == reference
    assert counters["frames"] == len(msgs) and counters["wrong_dlc"] > 0
    assert counters["out_of_range"] + counters["out_of_channel_range"] > 0


def test_fast_decoding_takes_the_status_of_the_frame_into_account() -> None:
    msgs = [pressure(0x3A2, 236_000 + i, status=i % 4) for i in range(40)]
    (got, counters), (want, reference) = decode_both(DEMO_SIGNALS, msgs)
    assert got == want and len(got) == 10
    assert counters == reference and counters["sensor_status"] == 30


def test_signals_the_layouts_cannot_express_decode_by_cantools(tmp_path: Path) -> None:
    """Big-endian and IEEE float signals (and a multiplexed message) fall back to cantools."""
    (tmp_path / "odd.dbc").write_text(ODD_DBC)
    signals = {"ODD.Motorola": {"channel": "plug_pressure_pa"},
               "ODD.Single": {"channel": "plug_pressure_pa"},
               "ODD.Little": {"channel": "reactor_pressure_pa"},
               "MUX.Value": {"channel": "plug_pressure_pa"}}
    rng = random.Random(3)
    msgs = [frame(0x100, rng.randbytes(8)) for _ in range(300)]
    msgs += [frame(0x101, bytes([i % 2]) + rng.randbytes(3)) for i in range(300)]
    (got, counters), (want, reference) = decode_both(
        signals, msgs, policy=AdapterPolicy(dbc_dir=tmp_path), dbc="odd.dbc")
    assert got == want and len(got) > 300
    assert counters == reference


ODD_DBC = """VERSION ""
NS_ :
BS_:
BU_: X
BO_ 256 ODD: 8 X
 SG_ Motorola : 7|16@0- (0.5,3) [-20000|20000] "" X
 SG_ Single : 16|32@1- (1,0) [-1e30|1e30] "" X
 SG_ Little : 48|12@1- (2.5,-1) [-6000|6000] "" X
BO_ 257 MUX: 4 X
 SG_ Selector M : 0|8@1+ (1,0) [0|255] "" X
 SG_ Value m1 : 8|16@1+ (1,0) [0|65535] "" X
SIG_VALTYPE_ 256 Single : 1;
"""


def test_dropped_ids_are_counted_and_logged_as_before(caplog: pytest.LogCaptureFixture) -> None:
    msgs = [frame(0x701, b"\x05") for _ in range(120)] + [frame(EEC1_ID, bytes(8))] * 5
    decoder_ = decoder()
    with caplog.at_level(logging.INFO, logger="plugwatch.adapters.can"):
        assert decoder_.decode_all(msgs) == []
    assert (decoder_.counters["unknown_id"], decoder_.counters["unmapped_id"],
            decoder_.counters["frames"]) == (120, 5, 125)
    assert [r.message.split(": ")[1] for r in caplog.records] == [
        "unknown_id #1", "unknown_id #10", "unknown_id #100"]
