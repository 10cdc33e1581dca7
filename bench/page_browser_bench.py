"""Control-room page speed in Debian's Chromium, on a real ``plugwatch serve`` over SQLite with
24 h of 1 Hz readings on four channels for 20 feeders (6.9 M rows, bulk-loaded, rollups rebuilt):

- the feeder page's first full render (navigation start → trend, facts and charts drawn;
  target < 1 s), against the trend call alone in the same run;
- a reading committed → its value on the feeder page over the event stream (p95 < 1 s),
  measured from just before the reading is posted (so it includes ingest);
- the overview (navigation start → 20 tiles drawn; target < 500 ms), against GET /v1/overview.

    python bench/page_browser_bench.py [--runs 10]

Prints the figures and writes docs/benchmarks/page_browser_bench.md (bench/page_bench.py
times the same three at the API, without the browser).
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import platform
import re
import socket
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/page_browser_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import httpx  # noqa: E402
from playwright.sync_api import Page, sync_playwright  # noqa: E402

from core.channels import BY_NAME, SOURCE_CODE  # noqa: E402
from service.db import make_engine, upgrade  # noqa: E402
from service.demo import DEMO_FEEDER, seed_demo  # noqa: E402
from service.feeders import create_feeder, feeder_public, list_feeders  # noqa: E402
from service.history.rollups import rebuild  # noqa: E402
from service.runtime import build_runtime  # noqa: E402
from service.schemas import FeederCreate  # noqa: E402
from service.settings import Settings  # noqa: E402

FEEDERS = 20
HISTORY_S = 86_400
CHANNELS = ("screw_torque_nm", "reactor_pressure_pa", "screw_speed_rad_s", "motor_current_a")
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
OUT = REPO_ROOT / "docs" / "benchmarks" / "page_browser_bench.md"
EXE = str(Path(sys.executable).with_name("plugwatch"))


def value(channel: str, feeder: int, i: int) -> float:
    wave = math.sin(i / 600.0 + feeder) * 0.03 + ((i * 7919 + feeder) % 100) / 10_000
    return {"screw_torque_nm": 101.0 * (1 + wave),
            "reactor_pressure_pa": 273_000.0 * (1 + wave / 5),
            "screw_speed_rad_s": 5.0 + wave, "motor_current_a": 42.0 * (1 + wave)}[channel]


def build_plant(url: str, data_dir: Path, end_us: int) -> list[int]:
    """20 feeders like the demo feeder and their day of readings, bulk-loaded, rollups rebuilt."""
    upgrade(url)
    runtime = build_runtime(Settings(database_url=url, data_dir=data_dir))
    try:
        seed_demo(runtime)
        with runtime.sessions() as session:
            demo_row = next(f for f in list_feeders(session) if f.name == DEMO_FEEDER)
            demo = feeder_public(session, demo_row)
            template = FeederCreate.model_validate({
                "name": "x", "geometry": demo.geometry, "drive": demo.drive.model_dump(),
                "feedstock_id": demo.feedstock_id,
                "max_plug_pressure_pa": demo.max_plug_pressure_pa})
            ids = [demo.id] + [create_feeder(session, template.model_copy(
                update={"name": f"feeder {n:02d}"})).id for n in range(2, FEEDERS + 1)]
            session.commit()
    finally:
        runtime.close()
    conn = sqlite3.connect(url.removeprefix("sqlite:///"))
    conn.execute("PRAGMA synchronous=NORMAL")
    start_us = end_us - HISTORY_S * 1_000_000
    for feeder in ids:
        for channel in CHANNELS:
            code = BY_NAME[channel].code
            conn.executemany("INSERT INTO readings VALUES (?, ?, ?, ?, ?)", (
                (feeder, code, start_us + i * 1_000_000, value(channel, feeder, i),
                 SOURCE_CODE["http"]) for i in range(HISTORY_S)))
        conn.commit()
    conn.close()
    engine = make_engine(url)
    with engine.begin() as c:
        rebuild(c, ids)
    engine.dispose()
    return ids


def serve(url: str, data_dir: Path, port: int, log: Path) -> tuple[subprocess.Popen[bytes], str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLUGWATCH_")}
    env.update(PLUGWATCH_DATABASE_URL=url, PLUGWATCH_DATA_DIR=str(data_dir),
               PLUGWATCH_DISPATCH_IN_SERVE="false")
    with log.open("w") as out:
        proc = subprocess.Popen([EXE, "serve", "--demo", "--simulate", "none", "--port",
                                 str(port)], env=env, stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        found = re.search(r"admin API key \(shown once\): (\S+)", log.read_text())
        if found:
            base = f"http://127.0.0.1:{port}"
            while time.monotonic() < deadline:
                try:
                    if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                        return proc, found.group(1)
                except httpx.TransportError:
                    pass
                time.sleep(0.1)
        time.sleep(0.1)
    proc.terminate()
    raise SystemExit(f"plugwatch serve did not start: {log.read_text()[-2000:]}")


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)]


def sign_in(page: Page, base: str, key: str) -> None:
    page.goto(f"{base}/signin")
    page.fill("#api-key", key)
    page.click("#signin-button")
    page.wait_for_url(f"{base}/")
    page.wait_for_selector("#tiles[data-loaded=true]")


LOADED = "performance.getEntriesByType('navigation')[0].domContentLoadedEventEnd"
"""When the page's HTML, CSS and scripts were in and parsed [ms from navigation start]"""


def renders(page: Page, urls: list[str], drawn: str) -> tuple[list[float], list[float]]:
    """For each URL: navigation start → ``body[drawn]`` (the page's own mark) [ms], and
    navigation start → DOMContentLoaded [ms] (the part no data call is in)."""
    times, loaded = [], []
    for url in urls:
        page.goto(url)
        page.wait_for_selector(f"body[{drawn}]")
        times.append(float(page.get_attribute("body", drawn) or "nan"))
        loaded.append(float(page.evaluate(LOADED)))
    return times, loaded


def feeder_renders(page: Page, base: str, ids: list[int], runs: int,
                   range_s: int = 3600) -> tuple[list[float], list[float]]:
    return renders(page, [f"{base}/feeders/{ids[n % len(ids)]}?range_s={range_s}"
                          for n in range(runs)], "data-first-render")


def overview_renders(page: Page, base: str, runs: int) -> tuple[list[float], list[float]]:
    return renders(page, [f"{base}/"] * runs, "data-overview-render")


def api_ms(base: str, key: str, path: str, runs: int) -> list[float]:
    times = []
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}) as client:
        for _ in range(runs):
            started = time.perf_counter()
            assert client.get(path, timeout=30).status_code == 200
            times.append((time.perf_counter() - started) * 1e3)
    return times


WATCH = """(shown) => {
    window.__seen = null;
    const look = () => {
        const el = document.querySelector("[data-fact=screw_torque_nm] .v");
        if (!el || !el.textContent.startsWith(shown)) return false;
        window.__seen = Date.now();
        return true;
    };
    const observer = new MutationObserver(() => { if (look()) observer.disconnect(); });
    observer.observe(document.getElementById("facts"), {childList: true, subtree: true,
                                                         characterData: true});
}"""
"""Record when the torque fact first shows ``shown`` (the browser's clock)"""


def live_latencies(page: Page, base: str, key: str, feeder: int, runs: int) -> list[float]:
    """Reading posted → its torque shown by the feeder page [ms], ``runs`` times."""
    page.goto(f"{base}/feeders/{feeder}")
    page.wait_for_selector("body[data-first-render]")
    page.wait_for_selector("#banner-live:has-text('● live')")
    latencies = []
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}) as client:
        for n in range(runs):
            torque = 150.0 + n + 0.5
            shown = f"{torque:.1f}"
            page.evaluate(WATCH, shown)
            sent_ms = time.time() * 1e3
            now = dt.datetime.now(dt.UTC).isoformat()
            answer = client.post("/v1/readings", json={"readings": [
                {"feeder_id": feeder, "time": now, "channel": "screw_torque_nm", "value": torque}]})
            assert answer.status_code == 200, answer.text
            page.wait_for_function("window.__seen !== null", timeout=10_000)
            latencies.append(float(page.evaluate("window.__seen")) - sent_ms)
            time.sleep(0.3)
    return latencies


def figures(label: str, values: list[float], target: float | None) -> str:
    p95 = percentile(values, 0.95)
    met = "" if target is None else (" (target met)" if p95 < target else " (**target missed**)")
    return (f"| {label} | {statistics.median(values):.0f} | {p95:.0f} | {max(values):.0f} | "
            f"{'' if target is None else f'< {target:.0f}'}{met} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=10)
    args = parser.parse_args(argv)
    started = dt.datetime.now(dt.UTC)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        url = f"sqlite:///{folder / 'page.db'}"
        t0 = time.perf_counter()
        ids = build_plant(url, folder, int(time.time() * 1e6))
        load_s = time.perf_counter() - t0
        print(f"plant: {FEEDERS} feeders × {len(CHANNELS)} channels × {HISTORY_S} s "
              f"loaded in {load_s:.0f} s")
        port = free_port()
        proc, key = serve(url, folder, port, folder / "serve.log")
        base = f"http://127.0.0.1:{port}"
        try:
            rows = measure(base, key, ids, args.runs)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    write(rows, started, load_s, args.runs)
    return 0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def measure(base: str, key: str, ids: list[int], runs: int) -> list[str]:
    end = dt.datetime.now(dt.UTC)

    def trend(hours: int) -> str:
        at = [(end - dt.timedelta(hours=h)).isoformat().replace("+00:00", "Z") for h in (hours, 0)]
        return f"/v1/feeders/{ids[0]}/trend?points=1000&start={at[0]}&end={at[1]}"

    trend_24h, trend_1h = trend(24), trend(1)
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_context(viewport={"width": 1600, "height": 1000}).new_page()
        sign_in(page, base, key)
        feeder_renders(page, base, ids, 2)  # warm: the first page load compiles the scripts
        feeder, feeder_loaded = feeder_renders(page, base, ids, runs)
        feeder_day, _ = feeder_renders(page, base, ids, runs, 86_400)
        overview, overview_loaded = overview_renders(page, base, runs)
        live = live_latencies(page, base, key, ids[1], max(runs, 20))
        browser.close()
    rows = [figures("feeder page first full render (1 h window, 4 charts)", feeder, 1000),
            figures("  of which the page itself loaded (DOMContentLoaded)", feeder_loaded, None),
            figures("feeder page first full render (24 h window, 4 charts)", feeder_day, 1000),
            figures("  baseline: GET trend, 1 h, 1000 points (Python client)",
                    api_ms(base, key, trend_1h, runs), None),
            figures("  GET trend, 24 h, 1000 points (Python client)",
                    api_ms(base, key, trend_24h, runs), None),
            figures("reading posted → value on the feeder page (SSE)", live, 1000),
            figures("overview render (20 tiles)", overview, 500),
            figures("  of which the page itself loaded (DOMContentLoaded)", overview_loaded, None),
            figures("  baseline: GET /v1/overview (Python client)",
                    api_ms(base, key, "/v1/overview", runs), None)]
    return rows


def write(rows: list[str], started: dt.datetime, load_s: float, runs: int) -> None:
    load = os.getloadavg()
    lines = [
        "# Control-room page speed in Chromium (`python bench/page_browser_bench.py`)", "",
        f"- Date: {started:%Y-%m-%d %H:%M} UTC; {runs} runs each (the SSE figure: "
        f"{max(runs, 20)} readings)",
        f"- Machine: {platform.platform()}, os.cpu_count() = {os.cpu_count()}, shared with "
        f"other work (load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f})",
        f"- Plant: {FEEDERS} feeders × {len(CHANNELS)} channels × 24 h at 1 Hz "
        f"({FEEDERS * len(CHANNELS) * HISTORY_S:,} readings) on SQLite, bulk-loaded with "
        f"rollups rebuilt in {load_s:.0f} s; one `plugwatch serve` process; Debian's "
        "Chromium, headless, 1600 × 1000",
        "- Page times are the browser's own clock from navigation start (signed in, scripts "
        "cached) to the page drawn: trend fetched, charts built, facts shown; the SSE figure "
        "runs from just before the reading's POST to the value on screen (ingest included)",
        "", "| what | median [ms] | p95 [ms] | max [ms] | target [ms] |",
        "| --- | ---: | ---: | ---: | --- |", *rows, ""]
    text = "\n".join(lines)
    print(text)
    OUT.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    raise SystemExit(main())
