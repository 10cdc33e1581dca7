"""CAN-bus drive and transducer telemetry: python-can for the bus, cantools for the DBC.

:class:`CanConfig` (built from a dict, so it lives in the feeder's JSON configuration) names the
interface, the DBC and the signal → channel mapping with its scaling. :class:`Decoder` turns
``can.Message`` into :class:`~adapters.base.Reading` and counts every kind of bad traffic
instead of failing; :class:`CanAdapter` runs it on a live bus (the replay adapter runs the same
decoder on a log file). See docs/can.md.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import time
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar, Literal

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage
from cantools.database.errors import UnsupportedDatabaseFormatError
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
)

from adapters.base import (
    DEFAULT_POLICY,
    Adapter,
    AdapterConfigError,
    AdapterOptions,
    AdapterPolicy,
    Sink,
    TransportError,
)
from adapters.can_fast import FastDecode, FastField, FastTarget, compile_frame
from core.channels import BY_NAME
from core.channels import NAMES as CHANNELS
from core.clock import EARLIEST
from core.drive import DEMO_DRIVE, DEMO_RATED_CURRENT_A
from core.limits import FUTURE_TOLERANCE_S
from core.reading import Reading

log = logging.getLogger("plugwatch.adapters.can")

DEFAULT_DBC = Path(__file__).with_name("dbc") / "plugwatch.dbc"
"""The shipped DBC: a CiA 402 drive, two pressure transducers and J1939 EEC1"""

Interface = Literal["virtual", "socketcan", "udp_multicast"]
DEFAULT_CHANNEL: dict[str, str] = {"virtual": "plugwatch", "socketcan": "can0",
                                   "udp_multicast": "239.74.163.2"}
"""python-can's own udp_multicast default is an IPv6 group, which loses every frame on a
loopback-only host without a word; its IPv4 group works once the interface is set up"""
BUS_OPTIONS: dict[str, frozenset[str]] = {
    "virtual": frozenset({"receive_own_messages", "rx_queue_size", "preserve_timestamps"}),
    "socketcan": frozenset({"receive_own_messages", "local_loopback", "fd",
                            "ignore_rx_error_frames"}),
    "udp_multicast": frozenset({"port", "hop_limit", "fd"}),
}
"""The ``can.Bus`` keyword arguments each interface's python-can class knows (4.x); anything
else a configuration passes is refused, as are values that are not booleans or integers"""
HARDWARE_FILTERING: frozenset[str] = frozenset({"socketcan"})
"""Interfaces that filter in the kernel; elsewhere python-can filters in Python, which is slower
than the decoder's own lookup and would also drop error frames"""

CAN_ERR_BUSOFF = 0x40
ERROR_CLASSES: dict[int, str] = {
    0x001: "tx_timeout", 0x002: "lost_arbitration", 0x004: "controller", 0x008: "protocol",
    0x010: "transceiver", 0x020: "no_ack", CAN_ERR_BUSOFF: "bus_off", 0x080: "bus_error",
    0x100: "restarted"}
"""Linux SocketCAN error classes (``linux/can/error.h``), carried in an error frame's ID"""

EARLIEST_S = EARLIEST.timestamp()
UNKNOWN_ID = "not in the DBC"

DEMO_SIGNALS: dict[str, dict[str, Any]] = {
    "DRIVE_TPDO1.TorqueActual": {"channel": "motor_torque_pct", "scale": 0.1},
    "DRIVE_TPDO1.VelocityActual": {"channel": "screw_speed_rad_s",
                                   "scale": 2 * math.pi / 60 / DEMO_DRIVE.gear_ratio},
    "DRIVE_TPDO2.CurrentActual": {"channel": "motor_current_a",
                                  "scale": DEMO_RATED_CURRENT_A / 1000},
    "PT_REACTOR.Pressure": {"channel": "reactor_pressure_pa", "scale": 1000.0,
                            "valid_when": {"Status": 0}},
    "PT_PLUG.Pressure": {"channel": "plug_pressure_pa", "scale": 1000.0,
                         "valid_when": {"Status": 0}},
}
"""The shipped DBC mapped for the demo feeder (95 N·m motor, 25:1 gearbox): torque per mille
→ percent (the service converts it to screw torque through the feeder's drive), motor rpm →
screw rad/s, current per mille → A, kPa → Pa"""


# ------------------------------------------------------------------------------ config


class SignalMap(BaseModel):
    """Where one DBC signal goes: ``value = physical × scale + offset`` in ``channel``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    channel: str
    scale: float = 1.0
    offset: float = 0.0
    valid_when: dict[str, int] = Field(
        default_factory=dict, description="Signals of the same frame that must hold these raw "
        "values for the reading to count (a transducer's status)")

    @field_validator("channel")
    @classmethod
    def _known_channel(cls, value: str) -> str:
        if value not in CHANNELS:
            raise ValueError(f"unknown channel {value!r}; known: {', '.join(sorted(CHANNELS))}")
        return value

    @field_validator("scale", "offset")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError("must be finite")
        return value


class CanConfig(BaseModel):
    """One feeder's CAN input, as it is kept in the feeder's JSON configuration."""

    model_config = ConfigDict(extra="forbid")

    feeder_id: int = Field(gt=0)
    interface: Interface = "socketcan"
    channel: str | None = Field(None, description="can0; a virtual bus name; an IPv4 group")
    bitrate: int = Field(1_000_000, gt=0, description="[bit/s]; socketcan takes it from "
                         "`ip link`, not from here")
    dbc: Path | None = Field(None, description="DBC file, inside the DBC directory (relative "
                             "to it, or absolute); default the shipped plugwatch.dbc")
    signals: dict[str, SignalMap] = Field(min_length=1, description='"MESSAGE.SIGNAL" → map')
    hardware_filters: bool | None = Field(None, description="default: where the kernel "
                                          "filters (socketcan)")
    bus_options: dict[str, Any] = Field(
        default_factory=dict, description="More keyword arguments for can.Bus, among those the "
        "interface knows (BUS_OPTIONS)")

    @field_validator("dbc")
    @classmethod
    def _inside_dbc_dir(cls, dbc: Path | None, info: ValidationInfo) -> Path | None:
        if dbc is None:
            return None
        policy = (info.context or {}).get("policy", DEFAULT_POLICY)
        folder = (policy.dbc_dir or DEFAULT_DBC.parent).resolve()
        resolved = (folder / dbc).resolve()
        if not resolved.is_relative_to(folder):
            raise ValueError(f"must lie in the DBC directory {folder} (PLUGWATCH_CAN_DBC_DIR)")
        return resolved

    @field_validator("bus_options")
    @classmethod
    def _known_options(cls, options: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        known = BUS_OPTIONS.get(info.data.get("interface", ""), frozenset())
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"{', '.join(unknown)}: not an option of this interface; known: "
                             f"{', '.join(sorted(known)) or 'none'}")
        odd = sorted(k for k, v in options.items() if not isinstance(v, bool | int))
        if odd:
            raise ValueError(f"{', '.join(odd)}: must be a boolean or an integer")
        return options

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], policy: AdapterPolicy = DEFAULT_POLICY
                  ) -> CanConfig:
        """Validate ``data`` within ``policy``; a bad field raises :class:`AdapterConfigError`
        naming it."""
        try:
            config = cls.model_validate(dict(data), context={"policy": policy})
        except ValidationError as error:
            detail = error.errors()[0]
            field = ".".join(str(p) for p in detail["loc"]) or "config"
            raise AdapterConfigError(f"can config: {field}: {detail['msg']}") from None
        config.check_channel()
        return config

    @property
    def resolved_channel(self) -> str:
        return self.channel or DEFAULT_CHANNEL[self.interface]

    @property
    def resolved_dbc(self) -> Path:
        return self.dbc or DEFAULT_DBC

    @property
    def filters_in_hardware(self) -> bool:
        if self.hardware_filters is None:
            return self.interface in HARDWARE_FILTERING
        return self.hardware_filters

    def check_channel(self) -> None:
        if self.interface != "udp_multicast":
            return
        try:
            group = ipaddress.IPv4Address(self.resolved_channel)
        except ValueError:
            group = None
        if group is None or not group.is_multicast:
            raise AdapterConfigError(
                f"can config: channel: udp_multicast needs an IPv4 multicast group "
                f"(224.0.0.0/4, e.g. {DEFAULT_CHANNEL['udp_multicast']}), got "
                f"{self.resolved_channel!r}; see docs/can.md")

    def bus_kwargs(self, filters: list[dict[str, Any]]) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus``."""
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.resolved_channel,
                                  "bitrate": self.bitrate, **self.bus_options}
        if self.filters_in_hardware:
            kwargs["can_filters"] = filters
        return kwargs


# ----------------------------------------------------------------------------- decoder


@dataclass(frozen=True, slots=True)
class _Target:
    signal: str
    channel: str
    scale: float
    offset: float
    dbc_low: float
    dbc_high: float
    channel_low: float
    channel_high: float
    valid_when: tuple[tuple[str, int], ...]


@dataclass(frozen=True, slots=True)
class _Field:
    """Where one little-endian integer signal lies in a frame read as one integer."""

    name: str
    shift: int
    mask: int
    sign_bit: int
    """0 for an unsigned signal"""
    scale: float
    offset: float

    def raw(self, word: int) -> int:
        raw = (word >> self.shift) & self.mask
        return raw - ((raw & self.sign_bit) << 1)

    @property
    def fast(self) -> FastField:
        return FastField(self.name, self.shift, self.mask.bit_length(), bool(self.sign_bit),
                         self.scale, self.offset)


@dataclass(frozen=True, slots=True)
class _Layout:
    """The mapped signals of one message, precomputed so a frame decodes with a few integer
    operations instead of cantools' generic path (cantools stays the reference: tests compare
    both on every mapped message, and a message this cannot express decodes by cantools)."""

    fields: tuple[_Field, ...]
    raw_fields: tuple[_Field, ...]

    def decode(self, data: bytes) -> tuple[dict[str, float], dict[str, int]]:
        """Physical values and raw ``valid_when`` values, as cantools' ``decode_simple``
        gives them (with and without scaling)."""
        word = int.from_bytes(data, "little")
        values = {f.name: f.raw(word) * f.scale + f.offset for f in self.fields}
        return values, {f.name: f.raw(word) for f in self.raw_fields}


@dataclass(frozen=True, slots=True)
class _Frame:
    message: DbcMessage
    targets: tuple[_Target, ...]
    raw_signals: tuple[str, ...]
    """Signals a ``valid_when`` reads (decoded a second time, unscaled)"""
    layout: _Layout | None
    """The fast decoding of the mapped signals; None: cantools decodes"""
    fast: FastDecode | None
    """The fast path of the whole frame, compiled (with a layout only)"""

    def decode(self, data: bytes) -> tuple[Mapping[str, Any], Mapping[str, Any]]:
        if self.layout is not None:
            return self.layout.decode(data)
        values = self.message.decode_simple(data, decode_choices=False)
        raw = (self.message.decode_simple(data, decode_choices=False, scaling=False)
               if self.raw_signals else {})
        return values, raw


class Decoder:
    """Turns frames into readings by the DBC and the mapping; counts what it cannot use."""

    def __init__(self, config: CanConfig, counters: Counter[str] | None = None,
                 source: str = "can", *, layouts: bool = True) -> None:
        """``layouts`` False decodes every frame by cantools (the reference the fast
        decoding is tested against)."""
        self.feeder_id = config.feeder_id
        self.source = source
        self.counters: Counter[str] = Counter() if counters is None else counters
        self.db = load_dbc(config.resolved_dbc)
        self._frames = _frames(self.db, config.signals, layouts, self.feeder_id, source)
        self._known = {(m.frame_id, m.is_extended_frame) for m in self.db.messages}

    def filters(self) -> list[dict[str, Any]]:
        """python-can ``can_filters`` passing exactly the mapped frames."""
        return [{"can_id": frame_id, "can_mask": 0x1FFFFFFF if extended else 0x7FF,
                 "extended": extended} for frame_id, extended in self._frames]

    def decode(self, msg: can.Message) -> list[Reading]:
        """The readings in one frame; [] for a frame that carries none (counted why)."""
        self.counters["frames"] += 1
        if msg.is_error_frame:
            self._error_frame(msg)
            return []
        if msg.is_remote_frame:
            self._count("remote_frames", msg, "remote frame", warn=False)
            return []
        frame = self._frames.get((msg.arbitration_id, msg.is_extended_id))
        if frame is None:
            self._unmapped(msg)
            return []
        if len(msg.data) != frame.message.length:
            # a PDO mapped differently from the DBC would decode to wrong values, not fail
            self._count("wrong_dlc", msg, f"DLC {len(msg.data)}, DBC says "
                        f"{frame.message.length}")
            return []
        return self._readings(frame, msg)

    def decode_all(self, msgs: Iterable[can.Message]) -> list[Reading]:
        """:meth:`decode` of each frame, the readings in order, with the same counters and
        log lines.

        Two fast paths: a frame whose ID nothing maps is counted and dropped before any
        decoding, and a frame whose every mapped signal has a precomputed layout and a good
        value is decoded, readings made, by one call of its message's compiled function
        (:mod:`adapters.can_fast`), without cantools or dicts. Any other frame, and any doubt, goes
        through :meth:`decode`, which counts why. One loop with its names bound up front: it
        is the replay's innermost.
        """
        out: list[Reading] = []
        frames, decode, counters = self._frames, self.decode, self.counters
        quiet = not log.isEnabledFor(logging.DEBUG)  # else every dropped frame is logged
        latest = time.time() + FUTURE_TOLERANCE_S
        fast = readings = unmapped = 0
        known = self._known
        for msg in msgs:
            key = (msg.arbitration_id, msg.is_extended_id)
            frame = frames.get(key)
            if frame is None:
                if not quiet or msg.is_error_frame or msg.is_remote_frame:
                    out += decode(msg)
                    continue
                if key in known:
                    unmapped += 1
                else:
                    self._drop_unknown(msg)
                fast += 1
                continue
            timestamp = msg.timestamp
            compiled = frame.fast
            if (compiled is None or msg.is_error_frame or msg.is_remote_frame
                    or not EARLIEST_S <= timestamp <= latest
                    or (got := compiled(msg.data, timestamp)) is None):
                out += decode(msg)
                continue
            out += got
            fast += 1
            readings += len(got)
        counters["frames"] += fast
        counters["readings_decoded"] += readings
        if unmapped:
            counters["unmapped_id"] += unmapped
        return out

    def _drop_unknown(self, msg: can.Message) -> None:
        """Count a frame the DBC does not know as :meth:`_unmapped` does, when DEBUG is not
        logged."""
        self.counters["unknown_id"] += 1
        if _power_of_ten(self.counters["unknown_id"]):
            self._log(logging.WARNING, "unknown_id", msg, UNKNOWN_ID)

    @property
    def most_readings_per_frame(self) -> int:
        """The most readings one frame can give [-]"""
        return max(len(frame.targets) for frame in self._frames.values())

    def is_bus_off(self, msg: can.Message) -> bool:
        return bool(msg.is_error_frame and msg.arbitration_id & CAN_ERR_BUSOFF)

    def _readings(self, frame: _Frame, msg: can.Message) -> list[Reading]:
        try:
            values, raw = frame.decode(bytes(msg.data))
        except (cantools.database.DecodeError, ValueError, KeyError) as error:
            self._count("decode_error", msg, str(error))
            return []
        moment = self._time(msg)
        if moment is None:
            return []
        readings = []
        for target in frame.targets:
            value = self._value(target, values, raw, msg)
            if value is not None:
                readings.append(Reading(self.feeder_id, moment, target.channel, value,
                                        self.source))
        self.counters["readings_decoded"] += len(readings)
        return readings

    def _value(self, target: _Target, values: Mapping[str, Any], raw: Mapping[str, Any],
               msg: can.Message) -> float | None:
        for signal, wanted in target.valid_when:
            if raw[signal] != wanted:
                self._count("sensor_status", msg, f"{signal}={raw[signal]}, {target.signal} "
                            f"not taken", warn=False)
                return None
        physical = float(values[target.signal])
        if not (math.isfinite(physical) and target.dbc_low <= physical <= target.dbc_high):
            self._count("out_of_range", msg, f"{target.signal}={physical:g} outside the DBC's "
                        f"{target.dbc_low:g} to {target.dbc_high:g}")
            return None
        value = physical * target.scale + target.offset
        if not target.channel_low <= value <= target.channel_high:
            self._count("out_of_channel_range", msg, f"{target.signal} → {target.channel}="
                        f"{value:g} outside {target.channel_low:g} to {target.channel_high:g}")
            return None
        return value

    def _time(self, msg: can.Message) -> datetime | None:
        """The frame's time, if the service would take it: after 2000, and not further ahead
        of this machine's clock than the service's default tolerance."""
        if not EARLIEST_S <= msg.timestamp <= time.time() + FUTURE_TOLERANCE_S:  # also NaN
            self._count("bad_timestamp", msg, f"timestamp {msg.timestamp!r} before 2000 or "
                        f"more than {FUTURE_TOLERANCE_S:g} s ahead of the clock")
            return None
        return datetime.fromtimestamp(msg.timestamp, UTC)

    def _error_frame(self, msg: can.Message) -> None:
        classes = [name for bit, name in ERROR_CLASSES.items() if msg.arbitration_id & bit]
        self._count("error_frames", msg, "error frame: " + (", ".join(classes) or "unclassified"))
        for name in classes:
            self.counters[f"error_frame:{name}"] += 1

    def _unmapped(self, msg: can.Message) -> None:
        if (msg.arbitration_id, msg.is_extended_id) in self._known:
            self._count("unmapped_id", msg, "in the DBC, no signal mapped", warn=False)
        else:
            self._count("unknown_id", msg, UNKNOWN_ID)

    def _count(self, kind: str, msg: can.Message, detail: str, *, warn: bool = True) -> None:
        self.counters[kind] += 1
        # the 1st, 10th, 100th ... of a kind: a flood of bad frames cannot flood the log
        warned = warn and _power_of_ten(self.counters[kind])
        self._log(logging.WARNING if warned else logging.DEBUG, kind, msg, detail)

    def _log(self, level: int, kind: str, msg: can.Message, detail: str) -> None:
        log.log(level, "feeder %d: %s #%d: id 0x%X: %s", self.feeder_id, kind,
                self.counters[kind], msg.arbitration_id, detail)


def _power_of_ten(n: int) -> bool:
    while n % 10 == 0:
        n //= 10
    return n == 1


def load_dbc(path: Path) -> Database:
    """Load a DBC strictly (overlapping signals refused); raise AdapterConfigError."""
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except (OSError, UnsupportedDatabaseFormatError, ValueError) as error:
        raise AdapterConfigError(f"can config: dbc: cannot load {path}: {error}") from None
    if not isinstance(db, Database):
        raise AdapterConfigError(f"can config: dbc: {path} is not a CAN database")
    return db


def _frames(db: Database, signals: Mapping[str, SignalMap], layouts: bool, feeder_id: int,
            source: str) -> dict[tuple[int, bool], _Frame]:
    targets: dict[str, list[_Target]] = {}
    for key, mapping in signals.items():
        message, target = _target(db, key, mapping)
        targets.setdefault(message.name, []).append(target)
    frames = {}
    for name, found in targets.items():
        message = db.get_message_by_name(name)
        raw = tuple(sorted({s for t in found for s, _ in t.valid_when}))
        layout = _layout(message, [t.signal for t in found], raw) if layouts else None
        fast = (None if layout is None else
                compile_frame(message.length, _fast_targets(found, layout), feeder_id, source))
        frames[(message.frame_id, message.is_extended_frame)] = _Frame(
            message, tuple(found), raw, layout, fast)
    return frames


def _fast_targets(targets: Sequence[_Target], layout: _Layout) -> list[FastTarget]:
    raw = {f.name: f.fast for f in layout.raw_fields}
    return [FastTarget(t.channel, f.fast, t.dbc_low, t.dbc_high, t.scale, t.offset,
                       t.channel_low, t.channel_high,
                       tuple((raw[name], wanted) for name, wanted in t.valid_when))
            for t, f in zip(targets, layout.fields, strict=True)]


def _layout(message: DbcMessage, scaled: Sequence[str], raw: Sequence[str]) -> _Layout | None:
    """The fast decoding of these signals, if each is a little-endian integer of a message
    without multiplexing; None otherwise."""
    if message.is_multiplexed():
        return None
    fields = [_field(message.get_signal_by_name(name)) for name in (*scaled, *raw)]
    if any(f is None for f in fields):
        return None
    found = [f for f in fields if f is not None]
    return _Layout(tuple(found[:len(scaled)]), tuple(found[len(scaled):]))


def _field(signal: Any) -> _Field | None:
    if signal.byte_order != "little_endian" or signal.is_float:
        return None
    length = int(signal.length)
    return _Field(signal.name, int(signal.start), (1 << length) - 1,
                  1 << (length - 1) if signal.is_signed else 0, signal.conversion.scale,
                  signal.conversion.offset)


def _target(db: Database, key: str, mapping: SignalMap) -> tuple[DbcMessage, _Target]:
    message_name, _, signal_name = key.partition(".")
    try:
        message = db.get_message_by_name(message_name)
        signal = message.get_signal_by_name(signal_name)
        for other in mapping.valid_when:
            message.get_signal_by_name(other)
    except KeyError as error:
        raise AdapterConfigError(f"can config: signals.{key}: no such message or signal in "
                                 f"the DBC ({error})") from None
    channel = BY_NAME[mapping.channel]
    low = -math.inf if signal.minimum is None else float(signal.minimum)
    high = math.inf if signal.maximum is None else float(signal.maximum)
    return message, _Target(signal.name, mapping.channel, mapping.scale, mapping.offset, low,
                            high, channel.low, channel.high, tuple(mapping.valid_when.items()))


# ----------------------------------------------------------------------------- adapter


class CanAdapter(Adapter):
    """Readings from a live CAN bus (socketcan at a plant; virtual and udp_multicast to test)."""

    name: ClassVar[str] = "can"
    source: ClassVar[str] = "can"

    def __init__(self, sink: Sink, options: AdapterOptions | None = None, *,
                 config: CanConfig | Mapping[str, Any]) -> None:
        super().__init__(sink, options)
        self.config = config if isinstance(config, CanConfig) else CanConfig.from_dict(config)
        self.decoder = Decoder(self.config, self.counters, self.source)
        self.bus: can.BusABC | None = None
        self._bus_off = False

    @classmethod
    def check_config(cls, config: Mapping[str, Any],
                     policy: AdapterPolicy = DEFAULT_POLICY) -> None:
        CanConfig.from_dict(config, policy)

    @classmethod
    def from_config(cls, sink: Sink, config: Mapping[str, Any],
                    policy: AdapterPolicy = DEFAULT_POLICY) -> CanAdapter:
        return cls(sink, config=CanConfig.from_dict(config, policy))

    def open(self) -> None:
        self._bus_off = False
        try:
            self.bus = can.Bus(**self.config.bus_kwargs(self.decoder.filters()))
        except can.CanInterfaceNotImplementedError as error:
            raise AdapterConfigError(f"can: interface {self.config.interface!r} cannot run "
                                     f"here: {error}") from error
        except (can.CanError, OSError) as error:
            raise TransportError(f"can: cannot open {self.config.interface} "
                                 f"{self.config.resolved_channel}: {error}") from error
        log.info("feeder %d: listening on %s", self.config.feeder_id, self.bus.channel_info)

    def receive(self, timeout_s: float) -> Sequence[Reading]:
        if self._bus_off:
            raise TransportError("can: bus off")
        bus = self.bus
        if bus is None:
            raise TransportError("can: bus not open")
        deadline = time.monotonic() + timeout_s
        readings: list[Reading] = []
        while len(readings) < self.options.batch_size:
            msg = _recv(bus, max(deadline - time.monotonic(), 0.0))
            if msg is None:
                break
            readings.extend(self.decoder.decode(msg))
            if self.decoder.is_bus_off(msg):
                # hand over what arrived before it; the next call reconnects
                self._bus_off = True
                break
        return readings

    def close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            bus.shutdown()


def _recv(bus: can.BusABC, timeout_s: float) -> can.Message | None:
    try:
        return bus.recv(timeout_s)
    except (can.CanError, OSError) as error:
        raise TransportError(f"can: receive failed: {error}") from error


__all__ = ["DEFAULT_DBC", "DEMO_SIGNALS", "CanAdapter", "CanConfig", "Decoder", "SignalMap",
           "load_dbc"]
