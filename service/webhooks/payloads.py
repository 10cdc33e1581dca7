"""Webhook bodies rendered from an alarm transition event.

``plugwatch``: the event itself as compact JSON. ``alertmanager``: the Prometheus Alertmanager
webhook format, version 4 (https://prometheus.io/docs/alerting/latest/configuration/
#webhook_config), one alert per message, so tools that take Alertmanager webhooks (Alerta,
Grafana OnCall, PagerDuty's Prometheus integration, ...) take PlugWatch alarms.
"""

from __future__ import annotations

import json
import math
from typing import Any

FORMATS = ("plugwatch", "alertmanager")
ZERO_TIME = "0001-01-01T00:00:00Z"
"""Go's zero time, which Alertmanager sends as endsAt while an alert fires"""

_FNV64_OFFSET = 0xCBF29CE484222325
_FNV64_PRIME = 0x100000001B3
_SEPARATOR = b"\xff"


def render(event: dict[str, Any], fmt: str, receiver: str, external_url: str = "") -> str:
    """The body of ``event`` in format ``fmt``; ``receiver`` names the subscription."""
    if fmt == "plugwatch":
        return _dumps(event)
    if fmt == "alertmanager":
        return _dumps(alertmanager(event, receiver, external_url))
    raise ValueError(f"unknown webhook format {fmt!r}; known: {', '.join(FORMATS)}")


def _dumps(document: Any) -> str:
    return json.dumps(_finite(document), separators=(",", ":"), ensure_ascii=False)


def _finite(value: Any) -> Any:
    # A NaN must not fail the alarm transaction that renders it, and JSON has no NaN.
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def fingerprint(labels: dict[str, str]) -> str:
    """Alertmanager's fingerprint of a label set: FNV-1a 64 over the sorted names and values,
    each followed by byte 0xff (prometheus/common model.LabelSet.Fingerprint), 16 hex digits."""
    digest = _FNV64_OFFSET
    for name in sorted(labels):
        for part in (name.encode(), _SEPARATOR, labels[name].encode(), _SEPARATOR):
            for byte in part:
                digest = ((digest ^ byte) * _FNV64_PRIME) & 0xFFFFFFFFFFFFFFFF
    return f"{digest:016x}"


def _label_set(labels: dict[str, str]) -> str:
    return "{" + ", ".join(f"{k}={json.dumps(v)}" for k, v in sorted(labels.items())) + "}"


def alertmanager(event: dict[str, Any], receiver: str, external_url: str = "") -> dict[str, Any]:
    """The Alertmanager v4 webhook document for one transition: one alert, grouped per alarm."""
    feeder, alarm = event["feeder"], event["alarm"]
    identity = {"alertname": str(alarm["rule"]), "feeder_id": str(feeder["id"])}
    labels = {**identity, "feeder": str(feeder["name"]), "severity": str(alarm["priority"]),
              "category": str(alarm["category"])}
    annotations = {"summary": str(alarm["title"]), "description": str(event["message"])}
    status = "firing" if event["active"] else "resolved"
    base = external_url.rstrip("/")
    alert = {
        "status": status, "labels": labels, "annotations": annotations,
        "startsAt": event.get("active_since") or event["time"],
        "endsAt": ZERO_TIME if event["active"] else event["time"],
        "generatorURL": f"{base}/v1/feeders/{feeder['id']}/status" if base else "",
        # Over the identity labels only, so a renamed feeder or re-prioritised rule stays
        # the same alert for the receiver's deduplication.
        "fingerprint": fingerprint(identity),
    }
    return {"version": "4", "groupKey": "{}:" + _label_set(identity), "truncatedAlerts": 0,
            "status": status, "receiver": receiver, "groupLabels": identity,
            "commonLabels": labels, "commonAnnotations": annotations, "externalURL": base,
            "alerts": [alert]}
