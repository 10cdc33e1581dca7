"""What the control-room browser tests share: Debian's Chromium through Playwright (never
Playwright's own browser download), keys and feeders made over HTTP, readings posted to a real
``plugwatch serve`` process, and signing in through the page."""

from __future__ import annotations

import math
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
from playwright.sync_api import Browser, Page, Playwright

from served import Served

CHROMIUM = Path("/usr/bin/chromium")
"""Debian's Chromium (scripts/ensure-chromium.sh installs it)"""
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
HEALTHY_TORQUE_NM = 101.0
"""The demo plant's healthy screw torque (docs/simulator.md) [N·m]"""
REACTOR_PRESSURE_PA = 273_000.0
"""The demo plant's reactor pressure [Pa]"""
SCREW_SPEED_RAD_S = 5.0
"""The demo plant's screw speed [rad/s]"""
SEIZED_TORQUE_NM = 2150.0
"""Above 95 % of the demo drive's rated 2185 N·m: seizure_torque_high_high [N·m]"""


def launch(playwright: Playwright) -> Browser:
    """Debian's Chromium, headless; fails (never skips) when it is not installed."""
    assert CHROMIUM.exists(), f"{CHROMIUM} is missing: run scripts/ensure-chromium.sh"
    return playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)


def create_key(site: Served, scope: str) -> str:
    made = httpx.post(f"{site.base}/v1/keys", headers=site.admin,
                      json={"name": f"page test {scope}", "scopes": [scope]}, timeout=10)
    assert made.status_code == 201, made.text
    key: str = made.json()["key"]
    return key


def add_feeders(site: Served, count: int) -> list[int]:
    """``count`` more feeders like the demo feeder (its geometry, drive, feedstock, bands)."""
    demo = httpx.get(f"{site.base}/v1/feeders", headers=site.admin, timeout=10).json()[0]
    ids = []
    for n in range(count):
        made = httpx.post(f"{site.base}/v1/feeders", headers=site.admin, timeout=10, json={
            "name": f"feeder {n + 2:02d}", "geometry": demo["geometry"], "drive": demo["drive"],
            "feedstock_id": demo["feedstock_id"],
            "max_plug_pressure_pa": demo["max_plug_pressure_pa"], "bands": demo["bands"]})
        assert made.status_code == 201, made.text
        ids.append(int(made.json()["id"]))
    return ids


def iso(t_s: float) -> str:
    return datetime.fromtimestamp(t_s, UTC).isoformat().replace("+00:00", "Z")


def healthy(feeder_id: int, t_s: float, wobble: float = 0.0) -> list[dict[str, Any]]:
    """One instant of healthy running on three channels."""
    torque = HEALTHY_TORQUE_NM * (1 + 0.03 * math.sin(t_s / 47.0 + wobble)
                                  + 0.01 * math.sin(t_s / 3.1))
    return [{"feeder_id": feeder_id, "time": iso(t_s), "channel": "screw_torque_nm",
             "value": round(torque, 2)},
            {"feeder_id": feeder_id, "time": iso(t_s), "channel": "reactor_pressure_pa",
             "value": REACTOR_PRESSURE_PA * (1 + 0.004 * math.sin(t_s / 90.0 + wobble))},
            {"feeder_id": feeder_id, "time": iso(t_s), "channel": "screw_speed_rad_s",
             "value": SCREW_SPEED_RAD_S}]


def post(site: Served, readings: list[dict[str, Any]]) -> None:
    """Readings in batches of at most 10,000; each batch is committed when its answer comes."""
    for at in range(0, len(readings), 10_000):
        sent = httpx.post(f"{site.base}/v1/readings", headers=site.admin, timeout=120,
                          json={"readings": readings[at:at + 10_000]})
        assert sent.status_code == 200, sent.text


def history(site: Served, feeder_ids: list[int], seconds: float, step_s: float = 1.0) -> None:
    """Healthy readings for ``feeder_ids`` over the last ``seconds``, ending now."""
    end = time.time()
    readings = [r for n, fid in enumerate(feeder_ids)
                for i in range(int(seconds / step_s))
                for r in healthy(fid, end - seconds + i * step_s, wobble=n)]
    post(site, readings)


class LiveFeed:
    """The plant running: every feeder's three channels posted once a second until stopped, so
    no feeder goes stale while a test looks at it; a seized feeder's torque at 10 Hz, past the
    high-high limit."""

    TICK_S = 1.0

    def __init__(self, site: Served, feeder_ids: list[int]) -> None:
        self.site, self.feeder_ids = site, feeder_ids
        self.seized_since: dict[int, float] = {}
        self.committed_until = 0.0
        """Event time up to which the feed's readings are committed [s since the epoch]"""
        self.ticked = threading.Condition()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> LiveFeed:
        self.thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self.stop.set()
        self.thread.join(10)

    def seize(self, feeder_id: int, seconds: float = 3.0) -> None:
        """Seize the feeder from now on; returns once ``seconds`` of seized readings (and the
        alarms they raise) are committed."""
        with self.ticked:
            since = self.seized_since.setdefault(feeder_id, time.time())
            self.ticked.wait_for(lambda: self.committed_until >= since + seconds, timeout=60)

    def _readings(self, last: float, now: float) -> list[dict[str, Any]]:
        readings = []
        for n, fid in enumerate(self.feeder_ids):
            if fid not in self.seized_since:
                readings += healthy(fid, now, wobble=n)
                continue
            steps = max(1, round((now - last) * 10))
            for i in range(1, steps + 1):  # 10 Hz since the last tick, in order
                t = last + (now - last) * i / steps
                readings += [{**r, "value": SEIZED_TORQUE_NM + 4 * math.sin(t * 5)}
                             if r["channel"] == "screw_torque_nm" else r
                             for r in healthy(fid, t, wobble=n)]
        return readings

    def _run(self) -> None:
        last = time.time()
        while not self.stop.wait(self.TICK_S - (time.time() - last) % self.TICK_S):
            now = time.time()
            try:
                post(self.site, self._readings(last, now))
            except (AssertionError, httpx.HTTPError):
                continue  # the server is going away at the end of the module
            last = now
            with self.ticked:
                self.committed_until = now
                self.ticked.notify_all()


def sign_in(page: Page, site: Served, key: str, path: str = "/") -> None:
    """Through the sign-in page, as a person would; ends on ``path`` once it has loaded."""
    page.goto(f"{site.base}{path}")
    page.wait_for_url("**/signin**")
    page.fill("#api-key", key)
    page.click("#signin-button")
    page.wait_for_url(f"{site.base}{path}")
    page.wait_for_selector("#banner-counts .count")
