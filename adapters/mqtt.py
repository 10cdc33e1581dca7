"""MQTT: readings from edge gateways, as plain JSON or as Sparkplug B, through aiomqtt.

JSON: ``<prefix>/feeders/<feeder id>/readings``, a payload of one reading
``{"channel": "screw_torque_nm", "value": 3100.0, "time": "2026-01-01T00:00:00Z"}`` or many,
``{"readings": [ ... ]}``. Sparkplug B: the edge node ``spBv1.0/<group>/…/<node>`` (and, if
given, one of its devices) feeds this feeder; metric names map to channels (by default a metric
named like a channel is that channel).

Delivery: QoS 1 on a persistent session (``clean_session=False``, a fixed client id), so the
broker keeps what arrives while PlugWatch is away; the pipeline ignores a re-sent reading, so
at-least-once delivery stores each reading once. A payload that cannot be read is counted by
kind (``bad_payload:json``, ``bad_payload:sparkplug``, ``unknown_metric``, ``unknown_alias``,
``sequence_gap``), never fatal. See docs/integrations.md.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, ClassVar

import aiomqtt

from adapters.base import (
    DEFAULT_POLICY,
    Adapter,
    AdapterConfigError,
    AdapterOptions,
    AdapterPolicy,
    Sink,
    TransportError,
)
from adapters.sparkplug import (
    NAMESPACE,
    NodeSession,
    Payload,
    SparkplugError,
    Topic,
    decode,
    metric_value,
    ms_time,
    rebirth_request,
)
from core.channels import NAMES as CHANNELS
from core.limits import MAX_BATCH_READINGS
from core.reading import Reading

log = logging.getLogger("plugwatch.adapters.mqtt")

MAX_READINGS_PER_MESSAGE = MAX_BATCH_READINGS // 2
"""A JSON message may carry this many readings: with a flush's worth buffered it still fits
one ingest batch"""
REBIRTH_INTERVAL_S = 5.0
"""At most one rebirth request per this long, however many messages cannot be read [s]"""


@dataclass(frozen=True)
class MqttConfig:
    """Where to subscribe and how topics map to the feeder."""

    feeder_id: int
    host: str = "127.0.0.1"
    port: int = 1883
    client_id: str = ""
    """Fixed client id of the persistent session (default ``plugwatch-feeder-<id>``)"""
    topic_prefix: str = "plugwatch"
    """JSON topics: ``<prefix>/feeders/<feeder id>/readings``; empty: no JSON topic"""
    sparkplug_group: str | None = None
    sparkplug_node: str | None = None
    sparkplug_device: str | None = None
    """None: the node's own metrics (NDATA); else this device's (DDATA)"""
    metrics: dict[str, str] = field(default_factory=dict)
    """Sparkplug metric name → channel; a metric named like a channel needs no entry"""
    keepalive_s: int = 30
    """MQTT keep-alive [s]"""

    @classmethod
    def from_dict(cls, config: Mapping[str, Any]) -> MqttConfig:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(config) - known)
        if unknown:
            raise AdapterConfigError(f"mqtt: unknown field {unknown[0]!r}; known: "
                                     f"{', '.join(sorted(known))}")
        try:
            made = cls(**config)
        except TypeError as error:
            raise AdapterConfigError(f"mqtt: {error}") from None
        made.check()
        return made

    def check(self) -> None:
        _require("feeder_id", isinstance(self.feeder_id, int) and self.feeder_id > 0,
                 "must be a positive integer")
        _require("port", isinstance(self.port, int) and 0 < self.port < 65536, "must be 1-65535")
        spark = (self.sparkplug_group, self.sparkplug_node)
        _require("sparkplug_node", (spark[0] is None) == (spark[1] is None),
                 "sparkplug_group and sparkplug_node go together")
        _require("topic_prefix", bool(self.topic_prefix) or spark[0] is not None,
                 "set a topic_prefix, a Sparkplug node, or both")
        for name in (self.topic_prefix, *(s for s in spark if s)):
            _require("topic", not set(name) & set("+#"), f"{name!r} must not hold + or #")
        bad = sorted(c for c in self.metrics.values() if c not in CHANNELS)
        _require("metrics", not bad, f"unknown channel {bad[0]!r}" if bad else "")

    @property
    def session_id(self) -> str:
        return self.client_id or f"plugwatch-feeder-{self.feeder_id}"

    @property
    def json_topic(self) -> str | None:
        return f"{self.topic_prefix}/feeders/{self.feeder_id}/readings" if self.topic_prefix \
            else None

    def subscriptions(self) -> list[str]:
        topics = [self.json_topic] if self.json_topic else []
        if self.sparkplug_group and self.sparkplug_node:
            base = f"{NAMESPACE}/{self.sparkplug_group}"
            topics += [f"{base}/+/{self.sparkplug_node}", f"{base}/+/{self.sparkplug_node}/+"]
        return topics


def _require(field_name: str, ok: bool, reason: str) -> None:
    if not ok:
        raise AdapterConfigError(f"mqtt.{field_name}: {reason}")


class MqttAdapter(Adapter):
    """Subscribes (QoS 1, persistent session) and turns messages into readings."""

    name: ClassVar[str] = "mqtt"
    source: ClassVar[str] = "mqtt"

    def __init__(self, sink: Sink, options: AdapterOptions | None = None, *,
                 config: MqttConfig) -> None:
        super().__init__(sink, options)
        config.check()
        self.config = config
        self.node = NodeSession()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._client: aiomqtt.Client | None = None
        self._last_rebirth = -REBIRTH_INTERVAL_S
        self._rebirth_due = False
        self._next: asyncio.Future[aiomqtt.Message] | None = None

    @classmethod
    def check_config(cls, config: Mapping[str, Any],
                     policy: AdapterPolicy = DEFAULT_POLICY) -> None:
        MqttConfig.from_dict(config)

    @classmethod
    def from_config(cls, sink: Sink, config: Mapping[str, Any],
                    policy: AdapterPolicy = DEFAULT_POLICY) -> MqttAdapter:
        return cls(sink, config=MqttConfig.from_dict(config))

    @property
    def subscribed(self) -> bool:
        """Connected, with every subscription acknowledged by the broker."""
        return self._client is not None

    def end_session(self) -> None:
        """Have the broker forget this adapter's persistent session and what it queued for it
        (a clean connect with its client id): for a feeder taken out of service. Not while the
        adapter runs."""

        async def clean() -> None:
            async with aiomqtt.Client(self.config.host, self.config.port, clean_session=True,
                                      identifier=self.config.session_id, timeout=5.0):
                pass

        try:
            asyncio.run(clean())
        except aiomqtt.MqttError as error:
            raise TransportError(f"mqtt: cannot end the session: {error}") from error

    # ------------------------------------------------------------------ the transport

    def open(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._client = self._loop.run_until_complete(self._connect())
        except aiomqtt.MqttError as error:
            raise TransportError(f"mqtt: cannot connect to {self.config.host}:"
                                 f"{self.config.port}: {error}") from error
        log.info("feeder %d: subscribed to %s on %s:%d", self.config.feeder_id,
                 ", ".join(self.config.subscriptions()), self.config.host, self.config.port)

    async def _connect(self) -> aiomqtt.Client:
        client = aiomqtt.Client(self.config.host, self.config.port,
                                identifier=self.config.session_id, clean_session=False,
                                keepalive=self.config.keepalive_s, timeout=5.0)
        await client.__aenter__()
        for topic in self.config.subscriptions():
            await client.subscribe(topic, qos=1)
        return client

    def receive(self, timeout_s: float) -> Sequence[Reading]:
        if self._loop is None or self._client is None:
            raise TransportError("mqtt: not connected")
        try:
            return self._loop.run_until_complete(self._gather(self._client, timeout_s))
        except aiomqtt.MqttError as error:
            self._next = None
            raise TransportError(f"mqtt: connection lost: {error}") from error

    async def _gather(self, client: aiomqtt.Client, timeout_s: float) -> list[Reading]:
        # The wait for the next message outlives a timeout: cancelling it could drop a message
        # it had already taken from the client's queue.
        readings: list[Reading] = []
        messages = client.messages
        if self._next is None:
            self._next = asyncio.ensure_future(anext(messages))
        done, _ = await asyncio.wait({self._next}, timeout=timeout_s)
        if not done:
            return readings
        message, self._next = self._next.result(), None
        while True:
            readings += self._readings(str(message.topic), bytes(message.payload or b""))
            if not len(messages) or len(readings) >= self.options.batch_size:
                break
            message = await anext(messages)
        if self._rebirth_due:
            await self._request_rebirth(client)
        return readings

    def close(self) -> None:
        loop, client, waiting = self._loop, self._client, self._next
        self._loop = self._client = self._next = None
        if loop is None:
            return
        if waiting is not None:
            waiting.cancel()
        try:
            if client is not None:
                loop.run_until_complete(client.__aexit__(None, None, None))
        except aiomqtt.MqttError:
            pass  # already gone: closing a dead connection has nothing to do
        finally:
            loop.close()

    # ------------------------------------------------------------------ the contents

    def _readings(self, topic: str, payload: bytes) -> list[Reading]:
        self.counters["frames"] += 1
        if topic == self.config.json_topic:
            return self._json(payload)
        try:
            return self._sparkplug(Topic.parse(topic), payload)
        except SparkplugError as error:
            self._bad("bad_payload:sparkplug", topic, str(error))
            return []

    def _json(self, payload: bytes) -> list[Reading]:
        try:
            body = json.loads(payload)
            items = body["readings"] if isinstance(body, dict) and "readings" in body else [body]
            if len(items) > MAX_READINGS_PER_MESSAGE:
                raise ValueError(f"{len(items)} readings in one message; at most "
                                 f"{MAX_READINGS_PER_MESSAGE}")
            return [self._json_reading(item) for item in items]
        except (ValueError, KeyError, TypeError, AttributeError) as error:
            self._bad("bad_payload:json", self.config.json_topic or "", repr(error))
            return []

    def _json_reading(self, item: Mapping[str, Any]) -> Reading:
        moment = datetime.fromisoformat(str(item["time"]).replace("Z", "+00:00"))
        if moment.tzinfo is None:
            raise ValueError("time must carry its UTC offset")
        value = item["value"]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError("value must be a number")
        return Reading(self.config.feeder_id, moment, str(item["channel"]), float(value),
                       self.source)

    def _sparkplug(self, topic: Topic, payload: bytes) -> list[Reading]:
        if topic.group != self.config.sparkplug_group or topic.node != self.config.sparkplug_node:
            self._bad("unknown_topic", topic.kind, "another edge node")
            return []
        message = decode(payload)
        if topic.kind == "NDEATH":
            if self.node.death(message):
                self.counters["node_deaths"] += 1
            return []
        if topic.kind in ("NBIRTH", "DBIRTH"):
            self.node.birth(topic.device, message)
            self.counters["births"] += 1
        elif topic.kind in ("NDATA", "DDATA", "DDEATH"):
            if not self.node.online:
                self._bad("unknown_alias", topic.kind, "data before a birth")
                self._rebirth_due = True
                return []
            if not self.node.in_sequence(message):
                self._bad("sequence_gap", topic.kind, f"seq {message.seq}")
                self._rebirth_due = True
        else:
            return []  # NCMD / DCMD / STATE: not readings
        if topic.device != self.config.sparkplug_device or topic.kind == "DDEATH":
            return []
        return list(self._metric_readings(topic.device, message))

    def _metric_readings(self, device: str | None, message: Payload) -> Iterator[Reading]:
        for metric in message.metrics:
            name = self.node.name_of(device, metric)
            if name is None:
                self._bad("unknown_alias", "metric", f"alias {metric.alias}")
                self._rebirth_due = True
                continue
            channel = self.config.metrics.get(name, name)
            if channel not in CHANNELS:
                continue  # a metric PlugWatch does not read (bdSeq, Node Control/…)
            if metric.is_null:
                continue  # no value known (births often say so)
            value = metric_value(metric)
            if value is None:
                self._bad("unknown_metric", name, "not a number")
                continue
            stamp = metric.timestamp if metric.HasField("timestamp") else message.timestamp
            yield Reading(self.config.feeder_id, ms_time(int(stamp)), channel, value,
                          self.source)

    async def _request_rebirth(self, client: aiomqtt.Client) -> None:
        self._rebirth_due = False
        if time.monotonic() - self._last_rebirth < REBIRTH_INTERVAL_S:
            return
        self._last_rebirth = time.monotonic()
        topic = f"{NAMESPACE}/{self.config.sparkplug_group}/NCMD/{self.config.sparkplug_node}"
        await client.publish(topic, rebirth_request(int(time.time() * 1000)), qos=0)
        self.counters["rebirth_requests"] += 1

    def _bad(self, kind: str, where: str, detail: str) -> None:
        self.counters[kind] += 1
        if _power_of_ten(self.counters[kind]):
            log.warning("feeder %d: %s #%d (%s): %s", self.config.feeder_id, kind,
                        self.counters[kind], where, detail)


def _power_of_ten(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1
