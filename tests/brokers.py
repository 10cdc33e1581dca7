"""Real MQTT brokers for the tests: the machine's Mosquitto on 127.0.0.1:1883 (shared: unique
topics and client ids per test), and a private Mosquitto a test may stop and start."""

from __future__ import annotations

import asyncio
import os
import shutil
import socket
import subprocess
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import aiomqtt
import pytest

SHARED = ("127.0.0.1", 1883)
T = TypeVar("T")


def unique(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:10]}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def answers(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


def require_shared_broker() -> None:
    if not answers(*SHARED):
        pytest.fail("Mosquitto is unreachable at 127.0.0.1:1883; run scripts/ensure-mosquitto.sh "
                    "— the MQTT tests never skip", pytrace=False)


def wait_for(check: Callable[[], T | None], timeout_s: float, what: str) -> T:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = check()
        if found:
            return found
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


async def publish_all(port: int, messages: list[tuple[str, bytes]], retain: bool = False,
                      host: str = "127.0.0.1") -> None:
    """Publish at QoS 1, each acknowledged by the broker before the next."""
    async with aiomqtt.Client(host, port, identifier=unique("pw-test-pub")) as client:
        for topic, payload in messages:
            await client.publish(topic, payload, qos=1, retain=retain)


def publish(messages: list[tuple[str, bytes]], port: int = SHARED[1], retain: bool = False) -> None:
    """Publish at QoS 1 (retained, with ``retain``; an empty retained payload clears a topic)."""
    asyncio.run(publish_all(port, messages, retain))


class PrivateBroker:
    """A Mosquitto of this test's own, with persistence, on a free port: stop() and start()
    restart it with its queued messages kept (it saves them on SIGTERM)."""

    def __init__(self, directory: Path) -> None:
        binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        if not Path(binary).exists():
            pytest.fail("mosquitto is not installed; run scripts/ensure-mosquitto.sh",
                        pytrace=False)
        self.binary, self.port = binary, free_port()
        self.config = directory / "mosquitto.conf"
        lines = [f"listener {self.port} 127.0.0.1", "allow_anonymous true", "persistence true",
                 f"persistence_location {directory}/", "autosave_interval 1",
                 "max_queued_messages 100000", "log_dest stderr"]
        if os.geteuid() == 0:
            lines.append("user root")  # keep root: the persistence directory is ours
        self.config.write_text("\n".join(lines) + "\n")
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen([self.binary, "-c", str(self.config)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_for(lambda: answers("127.0.0.1", self.port), 10.0, "the private broker")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)
        self.proc = None
