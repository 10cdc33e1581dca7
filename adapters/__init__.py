"""Adapters bring readings in: CAN-bus drive telemetry, MQTT (JSON and Sparkplug B), CAN log
replay, the simulated plant.

A lazy name → class registry (as python-can's ``can.interfaces``): ``import adapters`` never
imports a transport, so a missing CAN driver cannot break it. Every adapter hands its readings
to a :class:`~adapters.base.Sink` — the service's one ingest pipeline, locally or over HTTP.

>>> sorted(ADAPTERS)
['can', 'mqtt', 'replay', 'simulator']
"""

from __future__ import annotations

import importlib

from adapters.base import (
    DEFAULT_POLICY,
    SINK_SUMMARY,
    Adapter,
    AdapterConfigError,
    AdapterError,
    AdapterOptions,
    AdapterPolicy,
    Sink,
    TransportError,
)
from core.reading import Reading

ADAPTERS: dict[str, str] = {
    "can": "adapters.can:CanAdapter",
    "mqtt": "adapters.mqtt:MqttAdapter",
    "replay": "adapters.replay:ReplayAdapter",
    "simulator": "adapters.simulator:SimulatorAdapter",
}
"""Adapter name → ``module:Class``, imported only when asked for"""


def adapter_class(name: str) -> type[Adapter]:
    """The adapter class registered as ``name`` (imported now)."""
    try:
        target = ADAPTERS[name]
    except KeyError:
        raise AdapterConfigError(f"adapter: unknown {name!r}; known: "
                                 f"{', '.join(sorted(ADAPTERS))}") from None
    module, _, cls = target.partition(":")
    try:
        loaded: type[Adapter] = getattr(importlib.import_module(module), cls)
    except ImportError as error:
        raise AdapterConfigError(f"adapter {name!r} cannot load: {error}") from error
    return loaded


__all__ = ["ADAPTERS", "DEFAULT_POLICY", "SINK_SUMMARY", "Adapter", "AdapterConfigError",
           "AdapterError", "AdapterOptions", "AdapterPolicy", "Reading", "Sink",
           "TransportError", "adapter_class"]
