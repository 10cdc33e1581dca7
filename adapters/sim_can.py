"""The simulated plant on a CAN bus: its readings encoded with the shipped DBC, so the CAN path
(bus, filters, decoding, scaling) is exercised exactly as a plant's drive would exercise it."""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from itertools import groupby
from typing import Any

import can

from adapters.can import DEMO_SIGNALS, CanConfig, load_dbc
from core.reading import Reading

STATUS_OPERATION_ENABLED = 0x0637
"""CiA 402 statusword: ready, switched on, operation enabled, voltage enabled"""


SIMULATED_SIGNALS = ("DRIVE_TPDO1.TorqueActual", "DRIVE_TPDO1.VelocityActual",
                     "PT_REACTOR.Pressure")
"""The signals the simulated plant drives (its channels are torque, speed, reactor pressure)"""


def demo_can_config(feeder_id: int = 1, interface: str = "virtual",
                    channel: str | None = "plugwatch-demo") -> dict[str, Any]:
    """The CAN configuration of the demo feeder's drive and reactor transducer (the shipped
    :data:`~adapters.can.DEMO_SIGNALS`, less those the simulator does not drive)."""
    return {"feeder_id": feeder_id, "interface": interface, "channel": channel,
            "signals": {key: DEMO_SIGNALS[key] for key in SIMULATED_SIGNALS}}


class FrameEncoder:
    """Turn readings into the frames that carry them (the DBC mapping run backwards)."""

    def __init__(self, config: CanConfig) -> None:
        self.db = load_dbc(config.resolved_dbc)
        self.by_channel: dict[str, tuple[str, str, float, float]] = {}
        self.mapped: dict[str, set[str]] = {}
        for key, mapping in config.signals.items():
            message, signal = key.split(".", 1)
            self.by_channel[mapping.channel] = (message, signal, mapping.scale, mapping.offset)
            self.mapped.setdefault(message, set()).add(signal)
        self.counter = 0
        self.incomplete = 0
        """Frames not sent because a mapped signal had no reading (a dropout or a NaN)"""

    def frames(self, readings: Iterable[Reading]) -> Iterator[can.Message]:
        """Frames for readings in time order; readings of one instant share their frames."""
        for moment, group in groupby(readings, key=lambda r: r.time):
            values: dict[str, dict[str, float]] = {}
            for r in group:
                target = self.by_channel.get(r.channel)
                if target is None or not math.isfinite(r.value):
                    continue
                message, signal, scale, offset = target
                values.setdefault(message, {})[signal] = (r.value - offset) / scale
            for message, signals in values.items():
                if self.mapped[message] <= signals.keys():
                    yield self._frame(message, signals, moment.timestamp())
                else:  # a real drive sends no frame rather than a frame with a zero in it
                    self.incomplete += 1

    def _frame(self, name: str, signals: dict[str, float], timestamp_s: float) -> can.Message:
        message = self.db.get_message_by_name(name)
        data: dict[str, float] = {s.name: 0 for s in message.signals}
        if name == "DRIVE_TPDO1":
            data["Statusword"] = STATUS_OPERATION_ENABLED
        self.counter = (self.counter + 1) % 256
        if "Counter" in data:
            data["Counter"] = self.counter
        data.update(signals)
        payload = message.encode(data, scaling=True, strict=False)
        return can.Message(arbitration_id=message.frame_id, data=payload,
                           is_extended_id=message.is_extended_frame, timestamp=timestamp_s)


class CanSendSink:
    """Send readings as DBC-encoded frames on a bus (the simulator's ``--via can``)."""

    def __init__(self, config: CanConfig) -> None:
        self.encoder = FrameEncoder(config)
        kwargs = config.bus_kwargs([])
        if config.interface == "virtual":
            # keep the simulated time on the frames: a virtual bus would stamp them on send,
            # squeezing a faster-than-real-time run into a few wall seconds
            kwargs.setdefault("preserve_timestamps", True)
        self.bus = can.Bus(**kwargs)

    def close(self) -> None:
        self.bus.shutdown()

    def __call__(self, readings: Sequence[Reading]) -> None:
        for frame in self.encoder.frames(readings):
            self.bus.send(frame)
