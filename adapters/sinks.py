"""The remote sink: adapters that run apart from the service post their readings to it.

``HttpSink`` posts to ``/v1/readings`` with an ``ingest`` key and spools to disk while the
service is unreachable, draining in order afterwards, so a service restart loses nothing. A
batch the service refuses (422) names each bad reading: those are counted as ``rejected`` and
the rest is posted again, so the remote sink keeps every valid reading as the local one does.
(The in-process sink, for adapters ``plugwatch serve`` runs itself, is the service's own:
``service.sinks.PipelineSink``. Both end in the one ingest pipeline.)
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import httpx

from adapters.base import SINK_SUMMARY, AdapterConfigError
from core.limits import MAX_BATCH_READINGS
from core.reading import Reading

log = logging.getLogger("plugwatch.adapters")

COUNTED = ("stored", "duplicates", "conflicts", "not_derived")
"""The service's answer fields a sink adds up"""


def reading_json(r: Reading) -> dict[str, Any]:
    return {"feeder_id": r.feeder_id, "time": r.time.isoformat(), "channel": r.channel,
            "value": r.value, "source": r.source}


class HttpSink:
    """POST batches to ``{base_url}/v1/readings``; spool to ``spool_dir`` when unreachable."""

    def __init__(self, base_url: str, api_key: str, spool_dir: Path,
                 timeout_s: float = 10.0, client: httpx.Client | None = None) -> None:
        self.url = base_url.rstrip("/") + "/v1/readings"
        self.spool_dir = spool_dir
        self.spool_dir.mkdir(parents=True, exist_ok=True)
        self.client = client or httpx.Client(timeout=timeout_s, follow_redirects=False)
        self.headers = {"Authorization": f"Bearer {api_key}"}
        self.counters: Counter[str] = Counter()

    def __call__(self, readings: Sequence[Reading]) -> None:
        for i in range(0, len(readings), MAX_BATCH_READINGS):
            items = [reading_json(r) for r in readings[i:i + MAX_BATCH_READINGS]]
            if not self.drain() or not self._send(items):
                self._spool(items)

    def drain(self) -> bool:
        """Send spooled batches oldest first; True when the spool is empty."""
        for path in self._spooled():
            if not self._send(json.loads(path.read_text(encoding="utf-8"))["readings"]):
                return False
            path.unlink()
            self.counters["drained"] += 1
        return True

    def pending(self) -> int:
        """Batches waiting in the spool."""
        return len(self._spooled())

    def pending_readings(self) -> int:
        """Readings waiting in the spool."""
        return sum(len(json.loads(p.read_text(encoding="utf-8"))["readings"])
                   for p in self._spooled())

    def summary(self) -> dict[str, int]:
        """What became of every reading handed over; ``spooled``: still waiting to be sent."""
        return {**{name: self.counters[name] for name in SINK_SUMMARY},
                "spooled": self.pending_readings()}

    def close(self) -> None:
        self.client.close()

    def _send(self, items: list[dict[str, Any]]) -> bool:
        """True if the service took the batch: stored, or refused reading by reading (those
        counted and never retried, the rest sent again); False to keep it for later."""
        try:
            response = self.client.post(self.url, content=json.dumps({"readings": items}),
                                        headers={**self.headers,
                                                 "content-type": "application/json"})
        except httpx.TransportError as error:
            self.counters["unreachable"] += 1
            log.warning("service unreachable (%s); spooling", error)
            return False
        if response.status_code in (401, 403):
            raise AdapterConfigError(f"api_key: the service refused it ({response.status_code}: "
                                     f"{_detail(response)}); use a key with the ingest scope")
        if response.status_code == 413 or (response.status_code == 422
                                            and not _indexed(response) and len(items) > 1):
            # the service takes smaller batches than this one (its limits are settings)
            half = len(items) // 2
            return self._send(items[:half]) and self._send(items[half:])
        if response.status_code == 422:
            return self._resend_valid(items, response)
        if response.status_code >= 400:
            self.counters[f"http_{response.status_code}"] += 1
            return False
        self.counters["sent_batches"] += 1
        answer = response.json()
        for name in COUNTED:
            self.counters[name] += int(answer.get(name, 0))
        return True

    def _resend_valid(self, items: list[dict[str, Any]], response: httpx.Response) -> bool:
        rejected = _indexed(response) or set(range(len(items)))
        self.counters["rejected"] += len(rejected)
        log.warning("service rejected %d readings: %s", len(rejected), response.text[:500])
        rest = [item for i, item in enumerate(items) if i not in rejected]
        return self._send(rest) if rest else True

    def _spool(self, items: list[dict[str, Any]]) -> None:
        name = f"{self._next_index():012d}.json"
        tmp = self.spool_dir / (name + ".tmp")
        tmp.write_text(json.dumps({"readings": items}), encoding="utf-8")
        os.replace(tmp, self.spool_dir / name)  # atomic: a crash leaves no half batch
        self.counters["spooled_batches"] += 1

    def _spooled(self) -> list[Path]:
        return sorted(self.spool_dir.glob("*.json"))

    def _next_index(self) -> int:
        existing = [int(p.stem) for p in self._spooled() if p.stem.isdigit()]
        return max(existing, default=0) + 1


def _indexed(response: httpx.Response) -> set[int]:
    """The batch indices a 422 names (none when the batch as a whole was refused)."""
    try:
        detail = response.json().get("detail")
    except (ValueError, AttributeError):
        return set()
    if not isinstance(detail, list):
        return set()
    return {p["index"] for p in detail if isinstance(p, dict) and isinstance(p.get("index"), int)}


def _detail(response: httpx.Response) -> str:
    try:
        return str(response.json().get("detail"))[:200]
    except (ValueError, AttributeError):
        return response.text[:200]
