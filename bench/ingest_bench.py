"""HTTP batch ingest with alarms on and off against the raw driver's bulk path, and the latency
of the cached prediction and of the feeder status.

For each engine (an SQLite file in a temporary directory; a fresh PostgreSQL database) the
database is migrated, the demo feeder is seeded (and two more feeders) and two real servers are
started in subprocesses (``python -m cli serve``, i.e. ``plugwatch serve``, one uvicorn worker
each on 127.0.0.1 at a free port): one as configured (the alarm engine on), one with
``PLUGWATCH_ALARMS_ENABLED=false``. Batches of 5,000 readings, serialised to JSON before timing,
are posted with one keep-alive ``httpx.Client`` per server; each is validated, stored and
committed by the service before it answers. Batch by batch, in turn: one to the server with
alarms (the demo feeder), one to the server without (a second feeder), and the same number of
rows straight into the same ``readings`` table through the driver's bulk path (``sqlite3``
executemany with ``ON CONFLICT DO NOTHING``; psycopg ``COPY readings ... FROM STDIN``; one
transaction per batch) for a third feeder, so nothing conflicts and the three paths see the
same table size and the same load. The figures are the ratios of the rates. Last, the
prediction and the status endpoints are timed on the server with alarms, the model cache warm.
The readings are the demo feeder in normal operation, so the alarm engine runs but no rule
fires.

Writes ``ingest_bench.csv`` and ``ingest_bench.md`` to ``--out`` (default ``docs/benchmarks``)
and prints the table. ``--quick`` posts 4 batches and 100 requests per endpoint and engine
(smoke test, under a minute); ``--latency-only`` times only the GETs (``/healthz``, the
prediction, the status) on one server per engine, without ingest batches, and prints them
(writes no page); with ``--baseline-root DIR`` also on a server of the code checked out in DIR,
on the same database, request by request in turn (before and after under the same load)::

    python bench/ingest_bench.py [--quick] [--latency-only [--baseline-root DIR]] [--out DIR]
    python -m bench.ingest_bench [--quick] [--latency-only [--baseline-root DIR]] [--out DIR]

PostgreSQL must answer at ``host=127.0.0.1 port=5432 user=postgres`` (``scripts/
ensure-postgres.sh``); the benchmark database is dropped afterwards, even on error.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as dt
import http.client
import importlib.util
import json
import os
import platform
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/ingest_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import fastapi  # noqa: E402
import httpx  # noqa: E402
import numpy  # noqa: E402
import psycopg  # noqa: E402
import pydantic  # noqa: E402
import sqlalchemy  # noqa: E402
import uvicorn  # noqa: E402
from sqlalchemy import func, select  # noqa: E402

from core.channels import BY_NAME, SOURCE_CODE  # noqa: E402
from core.clock import to_us  # noqa: E402
from core.drive import DEMO_DRIVE  # noqa: E402
from service.db import make_engine, upgrade  # noqa: E402
from service.demo import DEMO_FEEDER, demo_geometry_in, seed_demo  # noqa: E402
from service.feeders import create_feeder  # noqa: E402
from service.runtime import build_runtime  # noqa: E402
from service.schemas import DriveIn, FeederCreate  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.tables import FeederRow, ReadingRow  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
STEM = "ingest_bench"

BATCH = 5_000
"""Readings per HTTP request and rows per raw transaction"""
WARMUP_BATCHES = 2
BATCHES = 100
QUICK_BATCHES = 4
PREDICTIONS = 1_000
QUICK_PREDICTIONS = 100
PREDICTION_WARMUP = 20

TARGET_READINGS_PER_S = {"sqlite": 200_000.0, "postgresql": 150_000.0}
"""End-to-end ingest target with alarms on, per engine [readings/s] (issue 11)"""
TARGET_RATIO = 0.30
"""End-to-end rate with alarms as a fraction of the raw driver's rate beside it [-]"""
TARGET_ALARMS_RATIO = 0.85
"""Rate with alarms on over the rate with alarms off [-]"""
TARGET_P50_MS = 1.0
"""Cached prediction and status, median latency through HTTP [ms]"""
TARGET_P99_MS = 3.0
"""… and 99th percentile [ms]"""

NOMINAL = {"screw_torque_nm": 340.0, "reactor_pressure_pa": 273e3, "screw_speed_rad_s": 5.0,
           "motor_current_a": 60.0, "plug_pressure_pa": 2.36e6}
"""Channels the readings cycle through and their nominal values: the demo feeder in normal
operation (273 kPa backpressure, the model's torque and peak plug pressure for it), so no alarm
rule fires (motor_torque_pct, which is converted, is left out)"""
CHANNELS = tuple(NOMINAL)
JITTER = 0.005
"""Readings scatter pseudo-randomly by up to ± this fraction around the nominal value [-]"""
START = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
STEP_US = 1_000
"""Time step between consecutive readings of a run [µs]"""
RAW_FEEDER = "bench raw-driver feeder"
NO_ALARMS_FEEDER = "bench alarms-off feeder"
PG_ADMIN_DSN = "host=127.0.0.1 port=5432 user=postgres dbname=test"
PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
SERVER_START_TIMEOUT_S = 60.0
INSERT_SQL = ("INSERT INTO readings (feeder_id, channel, ts_us, value, source) "
              "VALUES (?, ?, ?, ?, ?) ON CONFLICT DO NOTHING")
COPY_SQL = "COPY readings (feeder_id, channel, ts_us, value, source) FROM STDIN"

Row = tuple[int, int, int, float, int]


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True)
class Config:
    quick: bool
    out_dir: Path
    batches: int
    requests: int
    """Timed requests per latency endpoint"""
    latency_only: bool = False
    """Only the latency part (one server, no ingest batches), printed, no page written"""
    baseline_root: Path | None = None
    """With ``latency_only``: a checkout of other code whose server is timed beside"""


NO_ALARMS_ENV = {"PLUGWATCH_ALARMS_ENABLED": "false"}


def parse_args(argv: Sequence[str] | None) -> Config:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK_BATCHES} batches and {QUICK_PREDICTIONS} requests per "
                        "endpoint and engine (smoke test)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help="output directory (default: docs/benchmarks)")
    parser.add_argument("--latency-only", action="store_true",
                        help="only the latency part (healthz, prediction, status) on one "
                        "server per engine, printed; writes no page")
    parser.add_argument("--baseline-root", type=Path, default=None,
                        help="with --latency-only: also serve the code of this checkout on "
                        "the same database and time it beside, request by request")
    args = parser.parse_args(argv)
    return Config(quick=args.quick, out_dir=args.out,
                  batches=QUICK_BATCHES if args.quick else BATCHES,
                  requests=QUICK_PREDICTIONS if args.quick else PREDICTIONS,
                  latency_only=args.latency_only, baseline_root=args.baseline_root)


# ---------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Timed:
    """A sequence of timed operations."""

    count: int
    """Readings (ingest) or requests (prediction)"""
    seconds: list[float]
    """Duration of each batch or request [s]"""

    @property
    def total_s(self) -> float:
        return sum(self.seconds)

    @property
    def rate(self) -> float:
        return self.count / self.total_s

    def percentile_ms(self, q: float) -> float:
        return percentile(self.seconds, q) * 1e3


@dataclass(frozen=True)
class EngineResult:
    engine: str
    version: str
    http: Timed
    """Alarms on"""
    no_alarms: Timed
    raw: Timed
    latency: Latency

    @property
    def ratio(self) -> float:
        """With alarms, over the raw driver"""
        return self.http.rate / self.raw.rate

    @property
    def alarms_ratio(self) -> float:
        """With alarms over without"""
        return self.http.rate / self.no_alarms.rate


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile (0-100) with linear interpolation between order statistics."""
    ordered = sorted(values)
    rank = q / 100.0 * (len(ordered) - 1)
    low = int(rank)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (rank - low)


# ------------------------------------------------------------------------------ data


def reading_index(batch: int, i: int) -> int:
    return batch * BATCH + i


def reading_value(g: int) -> float:
    """The value of the run's ``g``-th reading: nominal ± :data:`JITTER`, never repeated twice
    in a row on a channel (no flat line)."""
    nominal = NOMINAL[CHANNELS[g % len(CHANNELS)]]
    return round(nominal * (1.0 + JITTER * ((g * 7919) % 1001 - 500) / 500.0), 3)


def http_bodies(feeder_id: int, batches: int) -> list[bytes]:
    """The JSON request bodies, one per batch, serialised before anything is timed."""
    start_us = to_us(START)
    bodies = []
    for b in range(batches):
        readings = []
        for i in range(BATCH):
            g = reading_index(b, i)
            moment = START + dt.timedelta(microseconds=g * STEP_US)
            assert to_us(moment) == start_us + g * STEP_US
            readings.append({"feeder_id": feeder_id,
                             "time": moment.isoformat(timespec="milliseconds")
                             .replace("+00:00", "Z"),
                             "channel": CHANNELS[g % len(CHANNELS)],
                             "value": reading_value(g), "source": "http"})
        bodies.append(json.dumps({"readings": readings}).encode())
    return bodies


def raw_batches(feeder_id: int, batches: int) -> list[list[Row]]:
    """The same readings as :func:`http_bodies`, as stored rows of another feeder."""
    start_us = to_us(START)
    codes = [BY_NAME[c].code for c in CHANNELS]
    source = SOURCE_CODE["http"]
    out = []
    for b in range(batches):
        rows = []
        for i in range(BATCH):
            g = reading_index(b, i)
            rows.append((feeder_id, codes[g % len(codes)], start_us + g * STEP_US,
                         reading_value(g), source))
        out.append(rows)
    return out


# --------------------------------------------------------------------------- databases


@contextlib.contextmanager
def postgres_database() -> Iterator[str]:
    """A fresh PostgreSQL database's SQLAlchemy URL; dropped afterwards, even on error."""
    name = f"plugwatch_bench_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(PG_ADMIN_DSN, autocommit=True, connect_timeout=5) as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    try:
        yield PG_URL.format(name=name)
    finally:
        with psycopg.connect(PG_ADMIN_DSN, autocommit=True, connect_timeout=5) as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def psycopg_dsn(url: str) -> str:
    return sqlalchemy.make_url(url).set(drivername="postgresql").render_as_string(
        hide_password=False)


def prepare(settings: Settings) -> tuple[str, int, int, int]:
    """Migrate, seed the demo feeder and two more (alarms off, raw path): (key, their ids)."""
    url = settings.resolved_database_url
    upgrade(url)
    runtime = build_runtime(settings)
    try:
        key = seed_demo(runtime)
        with runtime.sessions() as session:
            others = [create_feeder(session, FeederCreate(
                name=name, geometry=demo_geometry_in(), drive=DriveIn.of(DEMO_DRIVE))).id
                for name in (NO_ALARMS_FEEDER, RAW_FEEDER)]
            session.commit()
            demo = session.scalars(select(FeederRow.id).where(FeederRow.name == DEMO_FEEDER)).one()
            return key, demo, others[0], others[1]
    finally:
        runtime.close()


def count_readings(url: str, feeder_id: int) -> int:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return int(conn.execute(select(func.count()).select_from(ReadingRow)
                                    .where(ReadingRow.feeder_id == feeder_id)).scalar_one())
    finally:
        engine.dispose()


class RawWriter(Protocol):
    def write(self, rows: list[Row]) -> None: ...

    def close(self) -> None: ...


class SqliteWriter:
    """``sqlite3`` executemany, one transaction per batch, the service's connection pragmas."""

    def __init__(self, path: str) -> None:
        self.conn = sqlite3.connect(path, timeout=10.0, isolation_level=None)
        for pragma in ("journal_mode=WAL", f"synchronous={Settings().sqlite_synchronous}",
                       "foreign_keys=ON", "busy_timeout=10000"):
            self.conn.execute(f"PRAGMA {pragma}")

    def write(self, rows: list[Row]) -> None:
        self.conn.execute("BEGIN")
        self.conn.executemany(INSERT_SQL, rows)
        self.conn.execute("COMMIT")

    def close(self) -> None:
        self.conn.close()


class PostgresWriter:
    """psycopg ``COPY readings FROM STDIN`` (text format), one transaction per batch."""

    def __init__(self, dsn: str) -> None:
        self.conn = psycopg.connect(dsn)

    def write(self, rows: list[Row]) -> None:
        with self.conn.cursor() as cur, cur.copy(COPY_SQL) as copy:
            for row in rows:
                copy.write_row(row)
        self.conn.commit()

    def close(self) -> None:
        self.conn.close()


# ------------------------------------------------------------------------------ server


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@contextlib.contextmanager
def server(settings: Settings, log_path: Path, extra_env: dict[str, str],
           root: Path = REPO_ROOT) -> Iterator[str]:
    """``plugwatch serve`` of the code in ``root`` in a subprocess on a free port; its base
    URL. Stopped afterwards."""
    port = free_port()
    env = dict(os.environ)
    env.update(PLUGWATCH_DATABASE_URL=settings.resolved_database_url,
               PLUGWATCH_DATA_DIR=str(settings.data_dir),
               PYTHONPATH=os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH"))
                                          if p), **extra_env)
    command = [sys.executable, "-m", "cli", "serve", "--host", "127.0.0.1",
               "--port", str(port)]
    base = f"http://127.0.0.1:{port}"
    with log_path.open("wb") as log:
        process = subprocess.Popen(command, cwd=root, env=env, stdout=log,
                                   stderr=subprocess.STDOUT)
        try:
            wait_ready(process, base, log_path)
            yield base
        finally:
            stop(process)


def wait_ready(process: subprocess.Popen[bytes], base: str, log_path: Path) -> None:
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"server exited with {process.returncode}:\n"
                               f"{log_path.read_text(errors='replace')[-2000:]}")
        with contextlib.suppress(httpx.TransportError):
            if httpx.get(f"{base}/healthz", timeout=1.0).status_code == 200:
                return
        time.sleep(0.1)
    raise RuntimeError(f"server not ready after {SERVER_START_TIMEOUT_S:g} s:\n"
                       f"{log_path.read_text(errors='replace')[-2000:]}")


def stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)  # uvicorn's graceful shutdown
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)


# ------------------------------------------------------------------------------- timing


def post_batch(client: httpx.Client, body: bytes) -> float:
    """POST one pre-serialised batch; its wall time [s] (checked: every reading stored)."""
    start = time.perf_counter()
    response = client.post("/v1/readings", content=body)
    elapsed = time.perf_counter() - start
    if response.status_code != 200:
        raise RuntimeError(f"POST /v1/readings: {response.status_code} {response.text[:500]}")
    answer = response.json()
    if answer["stored"] != BATCH or answer["duplicates"] != 0:
        raise RuntimeError(f"POST /v1/readings stored {answer}, expected {BATCH} new readings")
    return elapsed


def write_raw(writer: RawWriter, rows: list[Row]) -> float:
    start = time.perf_counter()
    writer.write(rows)
    return time.perf_counter() - start


def time_ingest(alarms: httpx.Client, no_alarms: httpx.Client, writer: RawWriter,
                on: list[bytes], off: list[bytes], rows: list[list[Row]]
                ) -> tuple[Timed, Timed, Timed]:
    """Warm up, then in turn one batch with alarms, one without, one raw; the three timings."""
    timings: tuple[list[float], list[float], list[float]] = ([], [], [])
    for b, batch in enumerate(rows):
        measured = (post_batch(alarms, on[b]), post_batch(no_alarms, off[b]),
                    write_raw(writer, batch))
        if b >= WARMUP_BATCHES:
            for seconds, t in zip(timings, measured, strict=True):
                seconds.append(t)
    count = (len(rows) - WARMUP_BATCHES) * BATCH
    http, plain, raw = (Timed(count, seconds) for seconds in timings)
    return http, plain, raw


class KeepAlive:
    """One keep-alive HTTP/1.1 connection of the standard library's ``http.client``: a client
    that costs a few tens of µs a request, so a GET's time is the server's and the loopback's
    (httpx's own cost per request is several times that, timed beside it)."""

    def __init__(self, client: httpx.Client) -> None:
        url = client.base_url
        self.conn = http.client.HTTPConnection(url.host, url.port, timeout=120.0)
        self.headers = {"Authorization": client.headers["Authorization"]}

    def get(self, path: str) -> tuple[int, bytes]:
        self.conn.request("GET", path, headers=self.headers)
        response = self.conn.getresponse()
        return response.status, response.read()

    def close(self) -> None:
        self.conn.close()


def httpx_get(client: httpx.Client) -> Callable[[str], tuple[int, bytes]]:
    def get(path: str) -> tuple[int, bytes]:
        response = client.get(path)
        return response.status_code, response.content
    return get


def time_gets(targets: Sequence[tuple[Callable[[str], tuple[int, bytes]], str]], requests: int
              ) -> list[tuple[Timed, int]]:
    """Warm up, then ``requests`` rounds of one GET of each (client, path) in turn, so every
    target sees the same load; per target (timing, response bytes)."""
    sizes = [0] * len(targets)
    for _ in range(PREDICTION_WARMUP):
        for t, (get, path) in enumerate(targets):
            sizes[t] = len(checked(get, path))
    seconds: list[list[float]] = [[] for _ in targets]
    for _ in range(requests):
        for t, (get, path) in enumerate(targets):
            start = time.perf_counter()
            status, body = get(path)
            seconds[t].append(time.perf_counter() - start)
            if status != 200:
                raise RuntimeError(f"GET {path}: {status} {body[:500]!r}")
    return [(Timed(requests, s), size) for s, size in zip(seconds, sizes, strict=True)]


def checked(get: Callable[[str], tuple[int, bytes]], path: str) -> bytes:
    status, body = get(path)
    if status != 200:
        raise RuntimeError(f"GET {path}: {status} {body[:500]!r}")
    return body


def post_pressure(client: httpx.Client, feeder_id: int) -> None:
    """A reactor pressure reading a second ago: what the prediction needs."""
    moment = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)
    body = {"readings": [{"feeder_id": feeder_id, "time": moment.isoformat(),
                          "channel": "reactor_pressure_pa", "value": 273_000.0,
                          "source": "http"}]}
    response = client.post("/v1/readings", json=body)
    if response.status_code != 200:
        raise RuntimeError(f"POST /v1/readings: {response.status_code} {response.text[:500]}")


# -------------------------------------------------------------------------------- engines


def run_engine(engine: str, url: str, data_dir: Path, cfg: Config) -> EngineResult:
    data_dir.mkdir(parents=True, exist_ok=True)
    settings = Settings(database_url=url, data_dir=data_dir)
    key, feeder_id, plain_id, raw_id = prepare(settings)
    batches = WARMUP_BATCHES + cfg.batches
    on, off = http_bodies(feeder_id, batches), http_bodies(plain_id, batches)
    rows = raw_batches(raw_id, batches)
    writer: RawWriter
    if engine == "sqlite":
        database = sqlalchemy.make_url(url).database
        assert database is not None
        writer, version = SqliteWriter(database), f"SQLite {sqlite3.sqlite_version}"
    else:
        writer = PostgresWriter(psycopg_dsn(url))
        info = writer.conn.info.server_version
        version = f"PostgreSQL {info // 10_000}.{info % 10_000}"
    headers = {"Authorization": f"Bearer {key}", "Content-Type": "application/json"}
    try:
        with server(settings, data_dir / f"server-{engine}.log", {}) as base, \
                server(settings, data_dir / f"server-{engine}-no-alarms.log",
                       NO_ALARMS_ENV) as plain_base, \
                httpx.Client(base_url=base, headers=headers, timeout=120.0) as client, \
                httpx.Client(base_url=plain_base, headers=headers, timeout=120.0) as plain:
            http, no_alarms, raw = time_ingest(client, plain, writer, on, off, rows)
            (latency,) = time_latency([client], feeder_id, cfg.requests)
    finally:
        writer.close()
    expected = batches * BATCH
    stored = tuple(count_readings(url, f) for f in (feeder_id, plain_id, raw_id))
    if stored != (expected + 1, expected, expected):
        raise RuntimeError(f"{engine}: stored {stored} readings, expected "
                           f"({expected + 1}, {expected}, {expected})")
    return EngineResult(engine, version, http, no_alarms, raw, latency)


@dataclass(frozen=True)
class Latency:
    """The GETs timed on one server: the floor (``/healthz``), the prediction, the status."""

    healthz: Timed
    prediction: Timed
    status: Timed
    prediction_bytes: int
    status_bytes: int
    healthz_httpx: Timed
    """The same GETs through ``httpx.Client``, in the same rounds"""
    prediction_httpx: Timed
    status_httpx: Timed


def time_latency(clients: Sequence[httpx.Client], feeder_id: int,
                 requests: int) -> list[Latency]:
    """Post the reading the prediction needs, then time the endpoints of every client's
    server, interleaved request by request; one :class:`Latency` per client."""
    post_pressure(clients[0], feeder_id)
    paths = ("/healthz", f"/v1/feeders/{feeder_id}/prediction",
             f"/v1/feeders/{feeder_id}/status")
    lean = [KeepAlive(c) for c in clients]
    try:
        getters = [g for c, k in zip(clients, lean, strict=True) for g in (k.get, httpx_get(c))]
        timed = time_gets([(g, p) for g in getters for p in paths], requests)
    finally:
        for connection in lean:
            connection.close()
    per_getter = [timed[i:i + 3] for i in range(0, len(timed), 3)]
    return [Latency(mine[0][0], mine[1][0], mine[2][0], mine[1][1], mine[2][1],
                    via_httpx[0][0], via_httpx[1][0], via_httpx[2][0])
            for mine, via_httpx in zip(per_getter[0::2], per_getter[1::2], strict=True)]


def run_latency_engine(url: str, data_dir: Path, cfg: Config) -> list[Latency]:
    """``--latency-only``: one server (alarms on) of this code, and one of
    ``--baseline-root``'s if given, on the same database; no ingest batches."""
    data_dir.mkdir(parents=True, exist_ok=True)
    settings = Settings(database_url=url, data_dir=data_dir)
    key, feeder_id, _, _ = prepare(settings)
    headers = {"Authorization": f"Bearer {key}"}
    roots = [REPO_ROOT] + ([cfg.baseline_root] if cfg.baseline_root else [])
    with contextlib.ExitStack() as stack:
        clients = [stack.enter_context(httpx.Client(
            base_url=stack.enter_context(server(settings, data_dir / f"server-{i}.log", {},
                                                root)),
            headers=headers, timeout=120.0)) for i, root in enumerate(roots)]
        return time_latency(clients, feeder_id, cfg.requests)


def run_latency(cfg: Config) -> None:
    """Time the latency part on each engine and print it."""
    with tempfile.TemporaryDirectory(prefix="plugwatch-latency-bench-") as tmp:
        data_dir = Path(tmp) / "sqlite"
        results = [("sqlite", run_latency_engine(f"sqlite:///{data_dir / 'plugwatch.db'}",
                                                 data_dir, cfg))]
        with postgres_database() as pg_url:
            results.append(("postgresql", run_latency_engine(pg_url, Path(tmp) / "pg", cfg)))
    names = ["this code"] + ([f"baseline {cfg.baseline_root}"] if cfg.baseline_root else [])
    print(f"\n{'engine':<11} {'server':<12} {'path':<36} {'requests':>9} {'p50 ms':>8} "
          f"{'p99 ms':>8} {'p50 - floor':>12}")
    for engine, latencies in results:
        for name, latency in zip(names, latencies, strict=True):
            floor = latency.healthz.percentile_ms(50)
            for label, timed in latency_rows(latency):
                print(f"{engine:<11} {name[:12]:<12} {label.replace('`', ''):<36} "
                      f"{timed.count:>9,} {timed.percentile_ms(50):>8.3f} "
                      f"{timed.percentile_ms(99):>8.3f} {timed.percentile_ms(50) - floor:>12.3f}")
    print(f"({load_line()})")


def latency_rows(latency: Latency) -> list[tuple[str, Timed]]:
    return [("`GET /healthz` (floor), http.client", latency.healthz),
            ("`GET /v1/feeders/{id}/prediction`, http.client", latency.prediction),
            ("`GET /v1/feeders/{id}/status`, http.client", latency.status),
            ("`GET /healthz` (floor), httpx", latency.healthz_httpx),
            ("`GET /v1/feeders/{id}/prediction`, httpx", latency.prediction_httpx),
            ("`GET /v1/feeders/{id}/status`, httpx", latency.status_httpx)]


def run(cfg: Config) -> list[EngineResult]:
    results = []
    with tempfile.TemporaryDirectory(prefix="plugwatch-ingest-bench-") as tmp:
        data_dir = Path(tmp) / "sqlite"
        url = f"sqlite:///{data_dir / 'plugwatch.db'}"
        print(f"sqlite: {cfg.batches} × {BATCH} readings × 3 paths ...", flush=True)
        results.append(run_engine("sqlite", url, data_dir, cfg))
        print(f"postgresql: {cfg.batches} × {BATCH} readings × 3 paths ...", flush=True)
        with postgres_database() as pg_url:
            results.append(run_engine("postgresql", pg_url, Path(tmp) / "pg", cfg))
    return results


# -------------------------------------------------------------------------------- output


def http_stack() -> str:
    loop = "uvloop" if importlib.util.find_spec("uvloop") else "asyncio"
    http = "httptools" if importlib.util.find_spec("httptools") else "h11"
    return f"uvicorn {uvicorn.__version__} ({loop} event loop, {http} HTTP parser)"


def rows_of(r: EngineResult) -> list[tuple[str, str, Timed, str]]:
    """(measurement, label, timing, ratio) of one engine's results, in table order."""
    return [
        ("http_ingest_alarms", "HTTP `POST /v1/readings`, alarms on", r.http,
         f"{r.ratio:.3f} of raw, {r.alarms_ratio:.3f} of alarms off"),
        ("http_ingest_no_alarms", "HTTP `POST /v1/readings`, alarms off", r.no_alarms,
         f"{r.no_alarms.rate / r.raw.rate:.3f} of raw"),
        ("raw_bulk", raw_label(r.engine), r.raw, ""),
    ] + [(name, label, timed, "") for name, (label, timed)
         in zip(LATENCY_NAMES, latency_rows(r.latency), strict=True)]


LATENCY_NAMES = ("healthz", "prediction", "status", "healthz_httpx", "prediction_httpx",
                 "status_httpx")


def print_table(results: list[EngineResult]) -> None:
    print(f"\n{'engine':<11} {'path':<40} {'count':>9} {'s':>7} {'per s':>10} "
          f"{'p50 ms':>8} {'p99 ms':>8}  ratio")
    for r in results:
        for _, label, timed, ratio in rows_of(r):
            print(f"{r.engine:<11} {label.replace('`', ''):<40} {timed.count:>9,} "
                  f"{timed.total_s:>7.2f} {timed.rate:>10,.0f} {timed.percentile_ms(50):>8.2f} "
                  f"{timed.percentile_ms(99):>8.2f}  {ratio}")


def raw_label(engine: str) -> str:
    return "raw sqlite3 executemany" if engine == "sqlite" else "raw psycopg COPY"


CSV_FIELDS = ("engine", "measurement", "count", "batches", "batch_size", "seconds",
              "rate_per_s", "p50_ms", "p99_ms", "ratio_to_raw", "ratio_to_no_alarms")


def write_csv(results: list[EngineResult], path: Path) -> None:
    with path.open("w", newline="") as handle:
        out = csv.writer(handle)
        out.writerow(CSV_FIELDS)
        for r in results:
            for name, _, timed, _ in rows_of(r):
                ingest = name not in LATENCY_NAMES
                out.writerow([
                    r.engine, name, timed.count, len(timed.seconds) if ingest else "",
                    BATCH if ingest else "", f"{timed.total_s:.4f}", f"{timed.rate:.1f}",
                    f"{timed.percentile_ms(50):.3f}", f"{timed.percentile_ms(99):.3f}",
                    f"{timed.rate / r.raw.rate:.4f}" if ingest else "",
                    f"{r.alarms_ratio:.4f}" if name == "http_ingest_alarms" else ""])


def verdict(met: bool) -> str:
    return "**met**" if met else "**NOT met**"


def load_line() -> str:
    """The machine's load when the run ended (it is shared)."""
    try:
        one, five, _ = os.getloadavg()
    except OSError:
        return "load average unknown"
    return f"load average {one:.1f} (1 min), {five:.1f} (5 min) at the end of the run"


def write_markdown(results: list[EngineResult], cfg: Config, started: dt.datetime,
                   path: Path) -> None:
    command = "python bench/ingest_bench.py" + (" --quick" if cfg.quick else "")
    lines = [
        "# Ingest benchmark: HTTP batch ingest with alarms on and off against the raw driver; "
        "prediction and status latency",
        "",
        "Generated by `bench/ingest_bench.py`; every figure is from one run on the machine "
        "below, and every ratio compares figures measured in that same run.",
        "",
        f"- Date: {started:%Y-%m-%d %H:%M} UTC; run: `{command}`",
        f"- Machine: {platform.platform()}, {platform.machine()}, os.cpu_count() = "
        f"{os.cpu_count()}, shared: the client, both servers and the database run on these "
        f"CPUs, beside other work ({load_line()}). Absolute rates move with that load; the "
        "ratios, measured batch by batch in turn, much less.",
        f"- Python {platform.python_version()}, SQLAlchemy {sqlalchemy.__version__}, psycopg "
        f"{psycopg.__version__}, FastAPI {fastapi.__version__}, pydantic {pydantic.__version__}, "
        f"httpx {httpx.__version__}, numpy {numpy.__version__}, {http_stack()}",
        "- Databases: " + ", ".join(f"{r.engine}: {r.version}" for r in results),
        "",
        "## How it was measured",
        "",
        "- Servers: two subprocesses `python -m cli serve --host 127.0.0.1 --port <free>` "
        "(what `plugwatch serve` runs: `create_app(settings)` under `uvicorn.run`, one worker, "
        "log level info with the access log to a file), configured through "
        "`PLUGWATCH_DATABASE_URL` / `PLUGWATCH_DATA_DIR`: one as configured (the alarm engine "
        "on, the default: every reading evaluated in the batch's transaction, quiet stretches "
        "over arrays), one with `PLUGWATCH_ALARMS_ENABLED=false`. Both keep the rollups hook. "
        f"SQLite: a file in a temporary directory (WAL, synchronous="
        f"{Settings().sqlite_synchronous}, the service's default, as `service.db.make_engine` "
        "sets it); PostgreSQL: a fresh database on 127.0.0.1:5432, "
        "dropped afterwards. Migrated with `service.db.upgrade`, seeded with `seed_demo` (its "
        "admin key authenticates every request).",
        f"- Ingest: {cfg.batches} batches of {BATCH:,} readings per path "
        f"({cfg.batches * BATCH:,} readings) after {WARMUP_BATCHES} warm-up batches, each a "
        "`POST /v1/readings` through one keep-alive `httpx.Client` per server; bodies are JSON "
        "serialised before timing; a batch's time runs from sending the request to reading "
        "the response, which the service sends after validating, storing, evaluating and "
        f"committing the batch (every response checked: {BATCH:,} stored, 0 duplicates). "
        f"Readings cycle through {', '.join(CHANNELS)}, 1 ms apart from {START:%Y-%m-%d} (each "
        f"channel every {len(CHANNELS)} ms), none repeated; values are the demo feeder in "
        f"normal operation (nominal ± {JITTER:.1%}: "
        f"{', '.join(f'{k} {v:g}' for k, v in NOMINAL.items())}), so no rule fires; the demo "
        "feeder calibrates itself from its first healthy seconds meanwhile.",
        "- Raw driver, beside it in the same run: the same rows for a third feeder written "
        "into the same `readings` table — SQLite: `sqlite3` `executemany(INSERT ... ON "
        "CONFLICT DO NOTHING)` in one transaction per batch, with the service's pragmas; "
        "PostgreSQL: psycopg `COPY readings (...) FROM STDIN` (text format, `write_row`) in "
        "one transaction per batch; rows are built before timing. The three paths take turns "
        "batch by batch (alarms on, alarms off, raw), so they see the same table size and load.",
        f"- Latency: one `reactor_pressure_pa` reading posted, then {PREDICTION_WARMUP} "
        f"warm-up rounds (fill the caches) and {cfg.requests:,} timed rounds of one `GET` "
        "each of `/healthz`, the prediction and the status, in turn, through two keep-alive "
        "clients taking turns: the standard library's `http.client` (a few tens of µs of "
        "client a request: what the targets are judged on) and `httpx.Client` (several times "
        "that), server with alarms: all six see the same load; `/healthz` (a coroutine "
        "answering a constant) is the floor of uvicorn, the client and the loopback here.",
        "- Rates are readings (or requests) over the sum of the timed batches (or requests); "
        "p50 / p99 interpolate between order statistics.",
        "",
        "## Results",
        "",
        "| engine | path | readings / requests | time [s] | per second | p50 [ms] | p99 [ms] | "
        "ratio |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in results:
        for _, label, timed, ratio in rows_of(r):
            lines.append(f"| {r.engine} | {label} | {timed.count:,} | {timed.total_s:.2f} | "
                         f"{timed.rate:,.0f} | {timed.percentile_ms(50):.2f} | "
                         f"{timed.percentile_ms(99):.2f} | {ratio} |")
    lines += ["", "Response sizes: " + ", ".join(
        f"{r.engine} prediction {r.latency.prediction_bytes:,} B, status "
        f"{r.latency.status_bytes:,} B"
        for r in results) + ".", "", "## Targets (issue 11)", ""]
    for r in results:
        target = TARGET_READINGS_PER_S[r.engine]
        rate = r.http.rate
        lines += [
            f"- {r.engine}, alarms on, ≥ {target:,.0f} readings/s end to end in batches of "
            f"{BATCH:,}: {verdict(rate >= target)} — {rate:,.0f} readings/s "
            f"({rate / target:.2f}× the target) on this loaded machine.",
            f"- {r.engine}, alarms on, ≥ {TARGET_RATIO:.0%} of the raw driver beside it: "
            f"{verdict(r.ratio >= TARGET_RATIO)} — {r.ratio:.1%} of {r.raw.rate:,.0f} rows/s.",
            f"- {r.engine}, alarms on / alarms off ≥ {TARGET_ALARMS_RATIO:g}: "
            f"{verdict(r.alarms_ratio >= TARGET_ALARMS_RATIO)} — {r.alarms_ratio:.3f}.",
        ]
        for name, timed, via_httpx in (
                ("prediction", r.latency.prediction, r.latency.prediction_httpx),
                ("status", r.latency.status, r.latency.status_httpx)):
            p50, p99 = timed.percentile_ms(50), timed.percentile_ms(99)
            lines.append(
                f"- {r.engine}, {name} p50 ≤ {TARGET_P50_MS:g} ms and p99 ≤ {TARGET_P99_MS:g} "
                f"ms: {verdict(p50 <= TARGET_P50_MS and p99 <= TARGET_P99_MS)} — p50 "
                f"{p50:.2f} ms, p99 {p99:.2f} ms through `http.client`; the floor beside it, "
                f"`GET /healthz`: p50 {r.latency.healthz.percentile_ms(50):.2f} ms, p99 "
                f"{r.latency.healthz.percentile_ms(99):.2f} ms; through httpx p50 "
                f"{via_httpx.percentile_ms(50):.2f} ms, p99 {via_httpx.percentile_ms(99):.2f} "
                "ms.")
    lines += ["", "Where a batch's and a request's time goes, and what is left: "
              "`ingest_profile.md` (profiles, by hand)."]
    if cfg.quick:
        lines += ["", "*Quick run (smoke test): too few batches for stable figures.*"]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    if cfg.latency_only:
        run_latency(cfg)
        return 0
    started = dt.datetime.now(dt.UTC)
    clock = time.perf_counter()
    results = run(cfg)
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    print_table(results)
    write_csv(results, cfg.out_dir / f"{STEM}.csv")
    write_markdown(results, cfg, started, cfg.out_dir / f"{STEM}.md")
    print(f"\nwrote {STEM}.csv, {STEM}.md to {cfg.out_dir} in "
          f"{time.perf_counter() - clock:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
