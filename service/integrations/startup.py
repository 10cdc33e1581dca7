"""Which integrations ``plugwatch serve`` runs, where, and the threads that run them.

An integration that is off is never imported: asyncua, pymodbus and aiomqtt load only for the
servers the settings turn on, so a disabled integration costs neither start-up time nor memory.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable
from dataclasses import dataclass

from service.integrations.metrics import SYNC, multiprocess_dir
from service.integrations.runner import run_until_stopped
from service.runtime import Runtime
from service.settings import Settings

Worker = Callable[[threading.Event], object]

COUNTER_SYNC_S = 1.0
"""How often a worker copies its adapter and model counters to the multiprocess files [s]"""


@dataclass(frozen=True)
class Integration:
    name: str
    on: bool
    where: str
    """Where it listens or publishes (when on), or the setting that turns it on"""


def integrations(settings: Settings, base_url: str) -> list[Integration]:
    """Every integration with its state, for the start-up lines."""
    mode = "multiprocess" if multiprocess_dir() else "single process"
    access = "acknowledge register writable" if settings.modbus_writable else "read-only"
    return [
        Integration("metrics", True, f"{base_url}/metrics (read scope; counters {mode})"),
        Integration("opcua", settings.opcua_enabled,
                    f"{settings.opcua_endpoint} (user name + API key as password)"
                    if settings.opcua_enabled else "PLUGWATCH_OPCUA_ENABLED=true"),
        Integration("modbus", settings.modbus_enabled,
                    f"tcp://{settings.modbus_host}:{settings.modbus_port} unit 1 ({access})"
                    if settings.modbus_enabled else "PLUGWATCH_MODBUS_ENABLED=true"),
        Integration("mqtt publisher", settings.mqtt_publish_enabled,
                    f"mqtt://{settings.mqtt_host}:{settings.mqtt_port} "
                    f"{settings.mqtt_topic_prefix}/feeders/<id>/state, .../alarms/<rule>"
                    if settings.mqtt_publish_enabled else "PLUGWATCH_MQTT_PUBLISH_ENABLED=true"),
    ]


def startup_lines(settings: Settings, base_url: str) -> list[str]:
    return [f"integration {i.name}: {'on at ' if i.on else 'off; turn on with '}{i.where}"
            for i in integrations(settings, base_url)]


SERVERS: dict[str, tuple[str, str]] = {
    "opcua_enabled": ("service.integrations.opcua", "serve_opcua"),
    "modbus_enabled": ("service.integrations.modbus", "serve_modbus"),
    "mqtt_publish_enabled": ("service.integrations.mqtt_publish", "publish_forever"),
}
"""Setting that turns a server on → (module, its ``main(runtime, stopped)`` coroutine)"""


def integration_workers(runtime: Runtime) -> list[Worker]:
    """The background threads for the integrations that are on (in one process)."""
    return integration_servers(runtime) + per_process_workers(runtime)


def integration_servers(runtime: Runtime) -> list[Worker]:
    """The servers that are on: once per cluster (each binds its port)."""
    return [_server(runtime, module, main) for setting, (module, main) in SERVERS.items()
            if getattr(runtime.settings, setting)]


def per_process_workers(runtime: Runtime) -> list[Worker]:
    """What every serving process runs: its counters copied to the multiprocess files."""
    return [_counter_sync(runtime)] if multiprocess_dir() else []


def _server(runtime: Runtime, module: str, main: str) -> Worker:
    def serve(stop: threading.Event) -> None:
        # imported only when on: asyncua, pymodbus and aiomqtt cost nothing while off
        coroutine = getattr(importlib.import_module(module), main)
        run_until_stopped(lambda stopped: coroutine(runtime, stopped), stop)

    serve.__name__ = main
    return serve


def _counter_sync(runtime: Runtime) -> Worker:
    def metrics_counter_sync(stop: threading.Event) -> None:
        while not stop.wait(COUNTER_SYNC_S):
            SYNC.sync(runtime)

    return metrics_counter_sync
