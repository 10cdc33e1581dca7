"""The remote sink: adapters that run apart from the service post their readings to it.

``HttpSink`` posts to ``/v1/readings`` with an ``ingest`` key and spools to disk while the
service is unreachable, draining in order afterwards, so a service restart loses nothing. (The
in-process sink, for adapters ``plugwatch serve`` runs itself, is the service's own:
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

from adapters.base import AdapterConfigError
from core.limits import MAX_BATCH_READINGS
from core.reading import Reading

log = logging.getLogger("plugwatch.adapters")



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
            chunk = readings[i:i + MAX_BATCH_READINGS]
            body = json.dumps({"readings": [reading_json(r) for r in chunk]})
            if not self.drain() or not self._send(body):
                self._spool(body)

    def drain(self) -> bool:
        """Send spooled batches oldest first; True when the spool is empty."""
        for path in sorted(self.spool_dir.glob("*.json")):
            if not self._send(path.read_text(encoding="utf-8")):
                return False
            path.unlink()
            self.counters["drained"] += 1
        return True

    def pending(self) -> int:
        """Batches waiting in the spool."""
        return len(list(self.spool_dir.glob("*.json")))

    def _send(self, body: str) -> bool:
        """True if the service took the batch (stored, or refused as invalid: never retried)."""
        try:
            response = self.client.post(self.url, content=body, headers={
                **self.headers, "content-type": "application/json"})
        except httpx.TransportError as error:
            self.counters["unreachable"] += 1
            log.warning("service unreachable (%s); spooling", error)
            return False
        if response.status_code in (401, 403):
            raise AdapterConfigError(f"api_key: the service refused it ({response.status_code}); "
                                     "use a key with the ingest scope")
        if response.status_code == 422:
            self.counters["rejected_batches"] += 1
            log.warning("service rejected a batch: %s", response.text[:500])
            return True
        if response.status_code >= 400:
            self.counters[f"http_{response.status_code}"] += 1
            return False
        self.counters["sent_batches"] += 1
        return True

    def _spool(self, body: str) -> None:
        name = f"{self._next_index():012d}.json"
        tmp = self.spool_dir / (name + ".tmp")
        tmp.write_text(body, encoding="utf-8")
        os.replace(tmp, self.spool_dir / name)  # atomic: a crash leaves no half batch
        self.counters["spooled"] += 1

    def _next_index(self) -> int:
        existing = [int(p.stem) for p in self.spool_dir.glob("*.json") if p.stem.isdigit()]
        return max(existing, default=0) + 1
