"""Publishing to MQTT for other consumers: every alarm transition (QoS 1, in journal order) and
each feeder's live state (QoS 1, retained, whenever it changes), under
``PLUGWATCH_MQTT_TOPIC_PREFIX``:

    <prefix>/status                         "online" / "offline" (retained; the will)
    <prefix>/feeders/<id>/state             the live state (retained)
    <prefix>/feeders/<id>/alarms/<rule>     one message per journal entry (transition or action)

A journal row is passed on once the broker acknowledged it; a row the broker did not take is
published again after the reconnect, so a consumer sees each transition at least once.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
from typing import Any

import aiomqtt

from core.clock import iso_z
from service.integrations.live import FeederLive
from service.integrations.runner import LiveFeed, pause
from service.runtime import Runtime
from service.tables import JournalRow

log = logging.getLogger("plugwatch.integrations.mqtt")

RECONNECT_S = 1.0
"""Wait between connection attempts to the broker [s]"""


def state_payload(f: FeederLive) -> dict[str, Any]:
    """The retained state: values with their times (no ages, so it changes only with data)."""
    return {
        "feeder_id": f.feeder_id, "name": f.name,
        "channels": {name: {"value": p.value, "time": iso_z(p.ts_us)}
                     for name, p in sorted(f.channels.items())},
        "expected_screw_torque_nm": f.expected_torque_nm,
        "torque_band_low_nm": f.band_low_nm, "torque_band_high_nm": f.band_high_nm,
        "torque_ratio": f.torque_ratio, "load_ratio": f.load_ratio,
        "seizure_margin": f.seizure_margin,
        "inferred_plug_pressure_pa": f.inferred_plug_pressure_pa,
        "predicted_plug_pressure_pa": f.predicted_plug_pressure_pa,
        "calibration_k": f.calibration_k,
        "alarms": {a.rule: {"state": a.state, "active": a.active, "priority": a.priority}
                   for a in f.alarms},
    }


def transition_payload(row: JournalRow) -> dict[str, Any]:
    return {"journal_id": row.id, "feeder_id": row.feeder_id, "rule": row.rule,
            "event": row.event, "state": row.state, "priority": row.priority,
            "value": row.value, "limit": row.limit_value, "actor": row.actor,
            "message": row.message, "time": iso_z(row.event_us)}


async def publish_forever(runtime: Runtime, stopped: asyncio.Event) -> None:
    """Connect, publish, reconnect after a loss, until ``stopped``."""
    settings, prefix = runtime.settings, runtime.settings.mqtt_topic_prefix
    feed = LiveFeed(runtime)
    feed.start_from_now()
    will = aiomqtt.Will(f"{prefix}/status", b"offline", qos=1, retain=True)
    while not stopped.is_set():
        try:
            async with aiomqtt.Client(settings.mqtt_host, settings.mqtt_port, will=will,
                                      identifier=f"plugwatch-publisher-{os.getpid()}",
                                      timeout=10.0) as client:
                await client.publish(f"{prefix}/status", b"online", qos=1, retain=True)
                await _publish_until_lost(client, feed, prefix, stopped,
                                          settings.integrations_poll_s)
                await client.publish(f"{prefix}/status", b"offline", qos=1, retain=True)
                return
        except aiomqtt.MqttError as error:
            log.warning("MQTT publisher: %s; reconnecting in %g s", error, RECONNECT_S)
            if await pause(stopped, RECONNECT_S):
                return


async def _publish_until_lost(client: aiomqtt.Client, feed: LiveFeed, prefix: str,
                              stopped: asyncio.Event, poll_s: float) -> None:
    sent: dict[int, bytes] = {}
    while True:
        for row in await asyncio.to_thread(feed.journal):
            await client.publish(f"{prefix}/feeders/{row.feeder_id}/alarms/{row.rule}",
                                 json.dumps(transition_payload(row)).encode(), qos=1)
            feed.consumed(row)
        for state in await asyncio.to_thread(feed.states):
            body = json.dumps(state_payload(state)).encode()
            if sent.get(state.feeder_id) != body:
                await client.publish(f"{prefix}/feeders/{state.feeder_id}/state", body, qos=1,
                                     retain=True)
                sent[state.feeder_id] = body
        if await pause(stopped, poll_s):
            return

