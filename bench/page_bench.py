"""The control-room page's API at plant scale: the overview, a feeder's trend, and reading
committed → event delivered through the live event hub.

For each engine (an SQLite file in a temporary directory; a fresh PostgreSQL database, dropped
afterwards): the schema migrated, ``--feeders`` (20) feeders with the demo geometry and
feedstock, each with ``--hours`` (24) of 1 Hz readings on four channels (screw torque, reactor
pressure, screw speed, motor current) ending now, bulk-loaded through the driver
(``executemany`` / ``COPY``), their rollups rebuilt (``service.history.rollups.rebuild``, the
migration's backfill) and a calibration posted over the first hour (the domain function).

1. Overview: ``service.overview.overview`` serialised to JSON (what ``GET /v1/overview``
   does), ``--repeats`` times; the baseline, in the same run: what a page would otherwise do,
   ``service.status.feeder_status`` for every feeder (20 × ``GET /v1/feeders/{id}/status``).
   Target p95 < 500 ms.
2. Trend: ``service.trend.trend`` of a 24 h window at 1000 and 2000 points (10 min and 1 min
   buckets) and of a 10 min window (raw) for random feeders, serialised to JSON; baseline:
   ``service.readings.query_readings`` of the torque alone at the same bucket. Target p95 < 1 s.
3. Events: a subscriber on its own asyncio loop; batches of one second of four channels for
   one feeder committed through the service's pipeline every 50 ms (20 batches a second,
   coalesced to 4 events a second); per event, the time from the commit of the newest value
   it carries to its arrival at the subscriber. Its p95 is bounded by the 250 ms coalescing
   interval plus the hub's work.

Writes ``page_bench.md`` and ``page_bench.csv`` to ``--out`` (default docs/benchmarks)::

    python bench/page_bench.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import datetime as dt
import json
import math
import os
import platform
import random
import sqlite3
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/page_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import psycopg  # noqa: E402
import sqlalchemy  # noqa: E402
from sqlalchemy import select  # noqa: E402

from bench.ingest_bench import postgres_database  # noqa: E402
from core.channels import BY_NAME  # noqa: E402
from core.clock import from_us, now_us  # noqa: E402
from core.reading import Reading  # noqa: E402
from service.alarms.calibration import calibrate  # noqa: E402
from service.db import upgrade  # noqa: E402
from service.demo import DEMO_FEEDER, demo_geometry_in, seed_demo  # noqa: E402
from service.events import EventHub, Subscriber  # noqa: E402
from service.feeders import assign_feedstock, assignment_at, create_feeder  # noqa: E402
from service.history.rollups import rebuild  # noqa: E402
from service.overview import overview  # noqa: E402
from service.readings import query_readings  # noqa: E402
from service.runtime import Runtime, build_runtime  # noqa: E402
from service.schemas import DriveIn, FeederCreate  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.status import feeder_status  # noqa: E402
from service.tables import FeederRow  # noqa: E402
from service.trend import trend  # noqa: E402

STEM = "page_bench"
S = 1_000_000
CHANNELS = {"screw_torque_nm": 340.0, "reactor_pressure_pa": 2.73e5,
            "screw_speed_rad_s": 5.0, "motor_current_a": 40.0}


@dataclass(frozen=True)
class Config:
    feeders: int
    hours: int
    repeats: int
    out: Path


@dataclass
class Result:
    engine: str
    case: str
    n: int
    p50_ms: float
    p95_ms: float
    baseline: str
    baseline_p95_ms: float
    target_ms: float


def parse(argv: list[str] | None) -> Config:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="4 feeders, 2 h, few repeats")
    parser.add_argument("--feeders", type=int, default=20)
    parser.add_argument("--hours", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "docs" / "benchmarks")
    args = parser.parse_args(argv)
    if args.quick:
        return Config(4, 2, 5, args.out)
    return Config(args.feeders, args.hours, args.repeats, args.out)


@contextlib.contextmanager
def database(engine_name: str, tmp: Path) -> Iterator[str]:
    """A SQLite file in ``tmp``, or a fresh PostgreSQL database dropped afterwards."""
    if engine_name == "sqlite":
        yield f"sqlite:///{tmp / 'page.db'}"
        return
    with postgres_database() as url:
        yield url


def value(channel: str, i: int) -> float:
    base = CHANNELS[channel]
    return base * (1.0 + 0.03 * math.sin(i / 600.0) + ((i * 7919) % 100) / 10_000.0)


def prepare(cfg: Config, url: str, data_dir: Path) -> tuple[Runtime, list[int], int]:
    """The plant: feeders, history, rollups, calibrations; the runtime and the history's end."""
    upgrade(url)
    runtime = build_runtime(Settings(database_url=url, data_dir=data_dir), alarms=False)
    seed_demo(runtime)
    end_us = now_us() // S * S
    start_us = end_us - cfg.hours * 3600 * S
    with runtime.sessions() as session:
        ids = [session.scalars(select(FeederRow.id).where(FeederRow.name == DEMO_FEEDER)).one()]
        held = assignment_at(session, ids[0], now_us())
        assert held is not None  # the demo feeder has its feedstock
        for i in range(1, cfg.feeders):
            ids.append(create_feeder(session, FeederCreate(
                name=f"feeder {i + 1}", geometry=demo_geometry_in(),
                drive=DriveIn(motor_rated_torque_nm=95.0, gear_ratio=25.0,
                              drive_efficiency=0.92, rated_screw_speed_rad_s=6.0),
                max_plug_pressure_pa=2e6)).id)
        for fid in ids:  # the feedstock from before the history on
            assign_feedstock(session, fid, held.feedstock_id, start_us - S)
        session.commit()
    load(url, ids, start_us, end_us)
    with runtime.engine.begin() as conn:
        rebuild(conn)
    with runtime.sessions() as session:
        for fid in ids:
            calibrate(session, fid, start_us, start_us + 3600 * S, 10 * S, "bench")
        session.commit()
    return runtime, ids, end_us


def load(url: str, ids: list[int], start_us: int, end_us: int) -> None:
    codes = {name: BY_NAME[name].code for name in CHANNELS}

    def rows(fid: int) -> Iterator[tuple[int, int, int, float, int]]:
        for i, ts in enumerate(range(start_us, end_us, S)):
            for name, code in codes.items():
                yield fid, code, ts, value(name, i), 1

    if url.startswith("sqlite"):
        conn = sqlite3.connect(sqlalchemy.make_url(url).database or "")
        conn.execute("PRAGMA synchronous=NORMAL")
        for fid in ids:
            conn.executemany("INSERT INTO readings VALUES (?, ?, ?, ?, ?)", rows(fid))
            conn.commit()
        conn.close()
        return
    dsn = sqlalchemy.make_url(url).set(drivername="postgresql").render_as_string(False)
    with psycopg.connect(dsn) as pg:
        for fid in ids:
            with pg.cursor() as cur, cur.copy("COPY readings (feeder_id, channel, ts_us, value, "
                                              "source) FROM STDIN") as copy:
                for row in rows(fid):
                    copy.write_row(row)
            pg.commit()
        pg.execute("ANALYZE")
        pg.commit()


def timed(fn: Callable[[], object], repeats: int) -> list[float]:
    fn()  # warm: the model's unit result cached, the statements prepared
    out = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        out.append((time.perf_counter() - started) * 1e3)
    return out


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    pos = q * (len(ordered) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def bench_overview(engine: str, runtime: Runtime, ids: list[int],
                   repeats: int) -> Result:
    def page() -> None:
        with runtime.sessions() as session:
            overview(session, now_us()).model_dump_json()

    def per_feeder() -> None:
        with runtime.sessions() as session:
            for fid in ids:
                feeder_status(session, fid, []).model_dump_json()

    ours, base = timed(page, repeats), timed(per_feeder, repeats)
    return Result(engine, f"overview, {len(ids)} feeders", repeats, percentile(ours, 0.5),
                  percentile(ours, 0.95), f"{len(ids)} × feeder status",
                  percentile(base, 0.95), 500.0)


def bench_trend(engine: str, runtime: Runtime, ids: list[int], end_us: int, hours: int,
                repeats: int) -> list[Result]:
    rng = random.Random(7)
    out = []
    for span_s, points in ((hours * 3600, 1000), (hours * 3600, 2000), (600, 1000)):
        start_us = end_us - span_s * S

        def ours(points: int = points, start_us: int = start_us) -> None:
            with runtime.sessions() as session:
                trend(session, rng.choice(ids), start_us, end_us, points).model_dump_json()

        with runtime.sessions() as session:
            chosen = trend(session, ids[0], start_us, end_us, points)
        width = round(chosen.bucket_s * S) or None

        def base(width: int | None = width, start_us: int = start_us) -> None:
            with runtime.sessions() as session:
                query_readings(session, rng.choice(ids), "screw_torque_nm", start_us, end_us,
                               width, 100_000).model_dump_json()

        mine, theirs = timed(ours, repeats), timed(base, repeats)
        out.append(Result(engine, f"trend {span_s // 60} min, {points} points → bucket "
                          f"{chosen.bucket_s:g} s, {len(chosen.time_s)} columns", repeats,
                          percentile(mine, 0.5), percentile(mine, 0.95),
                          "torque alone, same bucket", percentile(theirs, 0.95),
                          1000.0))
    return out


def bench_events(engine: str, runtime: Runtime, fid: int, seconds: float) -> Result:
    """Commit → delivery latency through the hub, at 20 batches a second for one feeder."""
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    hub = runtime.hub
    subscriber = asyncio.run_coroutine_threadsafe(_subscribe(hub, loop), loop).result()
    committed: dict[float, float] = {}
    latencies: list[float] = []
    done = threading.Event()

    async def drain() -> None:
        while not done.is_set():
            subscriber.wake.clear()
            while subscriber.queue:
                event = subscriber.queue.popleft()
                if event.kind == "reading":
                    torque = json.loads(event.data)["channels"].get("screw_torque_nm")
                    if torque in committed:
                        latencies.append((time.perf_counter() - committed[torque]) * 1e3)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(subscriber.wake.wait(), 0.5)

    drained = asyncio.run_coroutine_threadsafe(drain(), loop)
    step = 0
    ends = time.perf_counter() + seconds
    while time.perf_counter() < ends:
        ts = now_us() - 2 * S
        torque = 300.0 + step * 1e-3
        batch = [Reading(fid, from_us(ts), name, torque if name == "screw_torque_nm" else
                         CHANNELS[name], "can") for name in CHANNELS]
        runtime.pipeline.ingest(batch)
        committed[torque] = time.perf_counter()
        step += 1
        time.sleep(0.05)
    time.sleep(0.5)
    done.set()
    drained.result(5)
    hub.unsubscribe(subscriber)
    loop.call_soon_threadsafe(loop.stop)
    thread.join(5)
    return Result(engine, f"event latency ({step} batches at 20/s, {len(latencies)} events)",
                  len(latencies), percentile(latencies, 0.5), percentile(latencies, 0.95),
                  "the 250 ms coalescing interval", 250.0, 1000.0)


async def _subscribe(hub: EventHub, loop: asyncio.AbstractEventLoop) -> Subscriber:
    return hub.subscribe(loop, None, None)


def write(results: list[Result], cfg: Config, started: dt.datetime) -> None:
    cfg.out.mkdir(parents=True, exist_ok=True)
    with (cfg.out / f"{STEM}.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["engine", "case", "n", "p50_ms", "p95_ms", "baseline",
                         "baseline_p95_ms", "target_ms"])
        for r in results:
            writer.writerow([r.engine, r.case, r.n, f"{r.p50_ms:.1f}", f"{r.p95_ms:.1f}",
                             r.baseline, f"{r.baseline_p95_ms:.1f}", f"{r.target_ms:.0f}"])
    lines = [
        "# Control-room page API benchmark", "",
        f"`python bench/page_bench.py` on {started:%Y-%m-%d %H:%M} UTC; {platform.node()}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared with "
        f"other work: compare ratios within a run), Python {platform.python_version()}.", "",
        f"{cfg.feeders} feeders × {cfg.hours} h of 1 Hz readings on 4 channels "
        f"({cfg.feeders * cfg.hours * 3600 * 4:,} rows), rollups rebuilt, each feeder "
        "calibrated. Times are the service's call plus JSON serialisation, in process.", "",
        "| engine | case | n | p50 [ms] | p95 [ms] | target [ms] | baseline | baseline p95 "
        "[ms] | ratio |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        lines.append(f"| {r.engine} | {r.case} | {r.n} | {r.p50_ms:.1f} | {r.p95_ms:.1f} | "
                     f"{r.target_ms:.0f} | {r.baseline} | {r.baseline_p95_ms:.1f} | "
                     f"{r.p95_ms / r.baseline_p95_ms:.2f} |")
    (cfg.out / f"{STEM}.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    cfg = parse(argv)
    started = dt.datetime.now(dt.UTC)
    results: list[Result] = []
    for engine in ("sqlite", "postgresql"):
        with tempfile.TemporaryDirectory() as tmp, database(engine, Path(tmp)) as url:
            runtime, ids, end_us = prepare(cfg, url, Path(tmp))
            try:
                results.append(bench_overview(engine, runtime, ids, cfg.repeats))
                results += bench_trend(engine, runtime, ids, end_us, cfg.hours, cfg.repeats)
                results.append(bench_events(engine, runtime, ids[-1], 6.0))
            finally:
                runtime.close()
            print(f"{engine}: done", flush=True)
    write(results, cfg, started)
    print((cfg.out / f"{STEM}.md").read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
