"""Alarm path benchmark: reading committed → webhook sent, and ingest with alarms on against off.

Latency, on SQLite (a file in a temporary directory) and on PostgreSQL (a fresh database): a
real server is started in a subprocess (``python -m cli serve --demo --simulate none``,
i.e. ``plugwatch serve --demo`` without its simulated plant, which would otherwise feed the demo
feeder live readings; default dispatcher settings, so the webhook dispatcher runs in-process and
polls every 0.2 s), a real HTTP receiver thread on 127.0.0.1 records when each webhook request
arrives (``time.time()``), a ``plugwatch`` webhook is subscribed for the demo feeder's
``seizure_torque_high`` rule and that rule's on- and off-delays are set to 0 through
``PATCH /v1/feeders/{id}`` (its ``bands``). Then each ``POST /v1/readings`` carries one
screw-torque reading that crosses the limit (1,900 N·m against 0.8 × 2,185 N·m) or returns
below it with the deadband (500 N·m), alternately, with event times 1 s apart in the past, so
each POST makes exactly one transition: ``activated`` and ``returned_to_normal`` alternate (never
acknowledged). A transition's latency is the receiver's arrival time minus the time the POST's
response arrived; the service commits the batch (readings, alarm row, journal, outbox) before it
answers, so this is an upper bound on "committed → request sent" less the response's trip. Each
POST waits for the previous transition's webhook, then a uniformly random pause in [0, poll
interval), so transitions fall at random phases of the dispatcher's poll loop.

Ingest ratio, on each engine: two servers at once, one with ``PLUGWATCH_ALARMS_ENABLED=true``
and one with ``false``, each on its own fresh database; batches of 5,000 readings of the demo
feeder in normal operation (no alarm fires; the readings of ``bench/ingest_bench.py``) are posted
to both alternately, batch by batch, so drift of the machine hits both alike. The figure is the
ratio of the two rates.

Writes ``alarm_bench.csv`` and ``alarm_bench.md`` to ``--out`` (default ``docs/benchmarks``) and
prints the table. ``--quick``: 45 transitions per engine and 4 ingest batches (smoke test)::

    python bench/alarm_bench.py [--quick] [--out DIR]
    python -m bench.alarm_bench [--quick] [--out DIR]

PostgreSQL must answer at ``host=127.0.0.1 port=5432 user=postgres`` (``scripts/
ensure-postgres.sh``); the benchmark databases are dropped afterwards, even on error.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as dt
import json
import math
import os
import platform
import random
import re
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/alarm_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import fastapi  # noqa: E402
import httpx  # noqa: E402
import psycopg  # noqa: E402
import pydantic  # noqa: E402
import sqlalchemy  # noqa: E402
from sqlalchemy import func, select  # noqa: E402

from bench.ingest_bench import (  # noqa: E402
    BATCH,
    CHANNELS,
    JITTER,
    NOMINAL,
    PG_ADMIN_DSN,
    WARMUP_BATCHES,
    free_port,
    http_bodies,
    http_stack,
    percentile,
    post_batch,
    postgres_database,
    stop,
    wait_ready,
)
from core.clock import from_us, to_us  # noqa: E402
from service.alarms.rules import DEFAULT_RULES  # noqa: E402
from service.db import make_engine, upgrade  # noqa: E402
from service.demo import DEMO_FEEDER  # noqa: E402
from service.tables import JournalRow, OutboxRow, ReadingRow, RuleStateRow  # noqa: E402
from service.webhooks.dispatcher import DispatchConfig  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
STEM = "alarm_bench"

RULE = "seizure_torque_high"
TORQUE_CHANNEL = "screw_torque_nm"
HIGH_NM = 1_900.0
"""Screw torque that crosses the rule's limit [N·m]"""
LOW_NM = 500.0
"""Screw torque below the limit less its deadband [N·m]"""
TRANSITIONS = 1_000
QUICK_TRANSITIONS = 45
WARMUP_TRANSITIONS = 10
"""Transitions made (and checked) before the timed ones; even, so timing starts on activated"""
QUICK_WARMUP_TRANSITIONS = 2
EVENT_STEP_S = 1
"""Event time between consecutive readings of the latency run [s]"""
EVENT_MARGIN_S = 120
"""The last reading's event time lies at least this far before the run's start [s]"""
ARRIVAL_TIMEOUT_S = 1.0
"""Longest wait for one transition's webhook before the next POST [s]; a webhook that comes
later still counts, with its real latency"""
LATE_GRACE_S = 1.0
"""Wait after the last POST for late webhooks [s]"""
INGEST_BATCHES = 40
QUICK_INGEST_BATCHES = 4
POLL_S = DispatchConfig().poll_interval_s
"""The default dispatcher's pause after a round that found nothing due [s]"""
SEED = 20_261_213

TARGET_P99_MS = 250.0
"""Reading committed → webhook request sent, 99th percentile, default dispatcher [ms]"""
TARGET_RATIO = 0.70
"""Ingest rate with alarm evaluation on as a fraction of the rate with it off [-]"""

LOST_NOTE = (
    "A lost transition is a POST whose reading should have changed the alarm but that made no "
    "webhook (no outbox message was written). Known cause when this was written: the "
    "wall-clock alarm tick of `plugwatch serve` (`service/background.py` → "
    "`AlarmEngine.tick`) reads every feeder's `rule_state` without a lock and writes all of it "
    "back at the end of its transaction; an ingest that commits in between (an activation, "
    "say) is overwritten, so the rule state forgets the transition while the alarm row keeps "
    "it, and the next opposite crossing agrees with the stale rule state and makes no "
    "transition either (the crossing after that resynchronises).")

KEY_LINE = re.compile(r"admin API key \(shown once\): (\S+)")


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True)
class Config:
    quick: bool
    out_dir: Path
    transitions: int
    warmup_transitions: int
    batches: int


def parse_args(argv: Sequence[str] | None) -> Config:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK_TRANSITIONS} transitions and {QUICK_INGEST_BATCHES} ingest "
                        "batches per engine (smoke test)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help="output directory (default: docs/benchmarks)")
    args = parser.parse_args(argv)
    return Config(quick=args.quick, out_dir=args.out,
                  transitions=QUICK_TRANSITIONS if args.quick else TRANSITIONS,
                  warmup_transitions=QUICK_WARMUP_TRANSITIONS if args.quick
                  else WARMUP_TRANSITIONS,
                  batches=QUICK_INGEST_BATCHES if args.quick else INGEST_BATCHES)


# ---------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Sample:
    """One timed transition; times are ``time.time()`` [s] in this or the server process."""

    transition: str
    post_s: float
    """The POST was sent"""
    response_s: float
    """Its response arrived (the batch, with the transition, was committed before)"""
    arrival_s: float
    """The webhook request arrived at the receiver"""
    enqueued_s: float | None
    """The outbox row was written, inside the batch's transaction (server clock)"""
    sent_s: float | None
    """The dispatcher started the request (its delivery log, server clock)"""

    @property
    def latency_s(self) -> float:
        return self.arrival_s - self.response_s


@dataclass(frozen=True)
class Stats:
    values_ms: list[float]

    @classmethod
    def of(cls, seconds: Sequence[float]) -> Stats:
        return cls([s * 1e3 for s in seconds])

    @property
    def count(self) -> int:
        return len(self.values_ms)

    def p(self, q: float) -> float:
        return percentile(self.values_ms, q) if self.values_ms else float("nan")

    @property
    def max(self) -> float:
        return max(self.values_ms) if self.values_ms else float("nan")

    @property
    def mean(self) -> float:
        return sum(self.values_ms) / len(self.values_ms) if self.values_ms else float("nan")


@dataclass(frozen=True)
class LatencyResult:
    engine: str
    samples: list[Sample]
    """The transitions whose webhook arrived"""
    posted: int
    """Timed POSTs, each meant to make one transition"""
    lost: list[str]
    """Event times of timed POSTs whose transition never reached the receiver"""
    wrong: list[str]
    """Webhooks with another transition than the POST should have made"""
    rated_torque_nm: float
    limit_nm: float
    webhooks_received: int
    """Webhook requests the receiver got in all (warm-up and retries included)"""
    retried: int
    """Timed transitions whose message took more than one attempt"""

    @property
    def latency(self) -> Stats:
        return Stats.of([s.latency_s for s in self.samples])

    def p_with_lost(self, q: float) -> float:
        """The ``q``-th percentile over every timed POST, a lost webhook as infinitely late."""
        finite = sorted(self.latency.values_ms)
        ordered = finite + [math.inf] * len(self.lost)
        rank = q / 100.0 * (len(ordered) - 1)
        if math.ceil(rank) >= len(finite):
            return math.inf
        return percentile(finite, q * (len(ordered) - 1) / (len(finite) - 1)) \
            if len(finite) > 1 else finite[0]

    @property
    def post(self) -> Stats:
        return Stats.of([s.response_s - s.post_s for s in self.samples])

    @property
    def to_send(self) -> Stats:
        """POST response → the dispatcher starts the request (poll wait, claim)"""
        return Stats.of([s.sent_s - s.response_s for s in self.samples if s.sent_s is not None])

    @property
    def on_wire(self) -> Stats:
        """The dispatcher starts the request → it arrives at the receiver"""
        return Stats.of([s.arrival_s - s.sent_s for s in self.samples if s.sent_s is not None])

    @property
    def enqueue_to_response(self) -> Stats:
        """Outbox row written (in the transaction) → POST response arrived"""
        return Stats.of([s.response_s - s.enqueued_s for s in self.samples
                         if s.enqueued_s is not None])


@dataclass(frozen=True)
class IngestRun:
    readings: int
    seconds: list[float]
    """Wall time of each timed batch [s]"""

    @property
    def total_s(self) -> float:
        return sum(self.seconds)

    @property
    def rate(self) -> float:
        return self.readings / self.total_s

    @property
    def batch(self) -> Stats:
        return Stats.of(self.seconds)


@dataclass(frozen=True)
class IngestResult:
    engine: str
    on: IngestRun
    off: IngestRun
    rule_state_rows: int
    """rule_state rows of the alarms-on database (1: the engine evaluated the demo feeder)"""

    @property
    def ratio(self) -> float:
        return self.on.rate / self.off.rate


@dataclass
class EngineResult:
    engine: str
    version: str
    latency: LatencyResult | None = None
    ingest: IngestResult | None = None
    notes: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------- receiver


@dataclass(frozen=True)
class Arrival:
    at_s: float
    """time.time() when the request line and headers had been read"""
    event_us: int
    transition: str
    message_id: str


class _Server(ThreadingHTTPServer):
    request_queue_size = 128
    daemon_threads = True


class Receiver:
    """A webhook receiver on 127.0.0.1 (``with Receiver() as r:``), answering 200 to every
    POST and recording, per alarm event time, the first arrival of its webhook."""

    def __init__(self) -> None:
        self.arrivals: dict[int, Arrival] = {}
        self.requests = 0
        self.bad: list[str] = []
        self._arrived = threading.Condition()
        self._server = _Server(("127.0.0.1", 0), self._handler())
        self.port = int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever, args=(0.05,),
                                        daemon=True, name="webhook-receiver")

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/hook"

    def __enter__(self) -> Receiver:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()

    def wait_for(self, event_us: int, timeout_s: float) -> Arrival | None:
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while event_us not in self.arrivals:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._arrived.wait(left)
            return self.arrivals[event_us]

    def _record(self, at_s: float, headers: dict[str, str], body: bytes) -> None:
        try:
            event = json.loads(body)
            event_us = to_us(dt.datetime.fromisoformat(event["time"]))
            arrival = Arrival(at_s, event_us, str(event["transition"]),
                              headers.get("webhook-id", ""))
        except (ValueError, KeyError, TypeError) as error:
            with self._arrived:
                self.requests += 1
                self.bad.append(f"{type(error).__name__}: {error}: {body[:200]!r}")
            return
        with self._arrived:
            self.requests += 1
            self.arrivals.setdefault(event_us, arrival)
            self._arrived.notify_all()

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"  # keep-alive, as a production receiver would

            def do_POST(self) -> None:
                at_s = time.time()
                body = self.rfile.read(int(self.headers.get("content-length", 0)))
                receiver._record(at_s, {k.lower(): v for k, v in self.headers.items()}, body)
                self.send_response(200)
                self.send_header("content-length", "2")
                self.end_headers()
                self.wfile.write(b"ok")

            def log_message(self, format: str, *args: Any) -> None:
                pass

        return Handler


# ------------------------------------------------------------------------------ server


@dataclass(frozen=True)
class Server:
    base: str
    key: str
    log_path: Path


def server_env(url: str, data_dir: Path, alarms: bool) -> dict[str, str]:
    """This process's environment without any ``PLUGWATCH_*`` setting (so every setting but
    these is the default), plus the database, data directory, alarm switch and loopback
    webhooks allowed (the receiver is a thread of the benchmark)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLUGWATCH_")}
    env.update(PLUGWATCH_DATABASE_URL=url, PLUGWATCH_DATA_DIR=str(data_dir),
               PLUGWATCH_ALARMS_ENABLED="true" if alarms else "false", PYTHONUNBUFFERED="1",
               PLUGWATCH_WEBHOOK_ALLOW_PRIVATE="127.0.0.1",  # the receiver is this process
               PYTHONPATH=os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH"))
                                          if p))
    return env


@dataclass(frozen=True)
class ServerSpec:
    url: str
    data_dir: Path
    name: str
    alarms: bool
    env: dict[str, str] = field(default_factory=dict)
    """More PLUGWATCH_* settings for this server"""
    workers: int = 1
    """``serve --workers``"""


@contextlib.contextmanager
def demo_servers(*specs: ServerSpec) -> Iterator[list[Server]]:
    """``plugwatch serve --demo --simulate none`` per spec, on a migrated database and a free
    port, all started before waiting for any; their URLs and the admin keys they printed.
    Stopped afterwards (SIGINT, then kill), even on error."""
    started: list[tuple[subprocess.Popen[bytes], str, Path]] = []
    with contextlib.ExitStack() as stack:
        try:
            for spec in specs:
                spec.data_dir.mkdir(parents=True, exist_ok=True)
                upgrade(spec.url)
                port = free_port()
                log_path = spec.data_dir / f"server-{spec.name}.log"
                log = stack.enter_context(log_path.open("wb"))
                command = [sys.executable, "-m", "cli", "serve", "--demo", "--simulate",
                           "none", "--host", "127.0.0.1", "--port", str(port),
                           "--workers", str(spec.workers)]
                process = subprocess.Popen(command, cwd=REPO_ROOT, stdout=log,
                                           stderr=subprocess.STDOUT,
                                           env={**server_env(spec.url, spec.data_dir,
                                                             spec.alarms), **spec.env})
                started.append((process, f"http://127.0.0.1:{port}", log_path))
            servers = []
            for (process, base, log_path), spec in zip(started, specs, strict=True):
                wait_ready(process, base, log_path)
                match = KEY_LINE.search(log_path.read_text(errors="replace"))
                if match is None:
                    raise RuntimeError(f"{spec.name}: no admin key in the server's output:\n"
                                       f"{log_path.read_text(errors='replace')[-2000:]}")
                servers.append(Server(base, match.group(1), log_path))
            yield servers
        finally:
            for process, _, _ in started:
                stop(process)


def client_for(server: Server) -> httpx.Client:
    return httpx.Client(base_url=server.base, timeout=120.0,
                        headers={"Authorization": f"Bearer {server.key}",
                                 "Content-Type": "application/json"})


def checked(response: httpx.Response, expected: int = 200) -> Any:
    if response.status_code != expected:
        raise RuntimeError(f"{response.request.method} {response.request.url.path}: "
                           f"{response.status_code} {response.text[:500]}")
    return response.json()


def demo_feeder(client: httpx.Client) -> dict[str, Any]:
    for feeder in checked(client.get("/v1/feeders")):
        if feeder["name"] == DEMO_FEEDER:
            return dict(feeder)
    raise RuntimeError(f"no feeder named {DEMO_FEEDER!r}")


# ----------------------------------------------------------------------------- latency


def iso(ts_us: int) -> str:
    return from_us(ts_us).isoformat().replace("+00:00", "Z")


def configure_latency(client: httpx.Client, receiver: Receiver) -> tuple[int, int, float, float]:
    """Zero the rule's delays and subscribe the receiver: (feeder id, webhook id, rated torque,
    limit), checked against the two torque levels."""
    feeder = demo_feeder(client)
    rule = DEFAULT_RULES[RULE]
    rated = float(feeder["rated_screw_torque_nm"])
    limit = rule.limit * rated
    if not (limit < HIGH_NM and limit * (1.0 - rule.deadband) > LOW_NM):
        raise RuntimeError(f"torques {HIGH_NM:g} / {LOW_NM:g} N·m do not straddle the limit "
                           f"{limit:g} N·m (deadband {rule.deadband:g})")
    bands = dict(feeder.get("bands") or {})
    rules = dict(bands.get("rules") or {})
    rules[RULE] = {**rules.get(RULE, {}), "on_delay_s": 0, "off_delay_s": 0}
    bands["rules"] = rules
    patched = checked(client.patch(f"/v1/feeders/{feeder['id']}", json={"bands": bands}))
    if patched["bands"]["rules"][RULE] != rules[RULE]:
        raise RuntimeError(f"PATCH bands not applied: {patched['bands']}")
    webhook = checked(client.post("/v1/webhooks", json={
        "url": receiver.url, "format": "plugwatch",
        "filters": {"feeder_ids": [feeder["id"]], "rules": [RULE]}}), 201)
    return int(feeder["id"]), int(webhook["id"]), rated, limit


@dataclass(frozen=True)
class Posted:
    """One timed POST: the transition it should make and when."""

    expected: str
    event_us: int
    post_s: float
    response_s: float


def drive_transitions(client: httpx.Client, receiver: Receiver, feeder_id: int,
                      cfg: Config) -> list[Posted]:
    """Post one crossing reading at a time, each after the previous one's webhook arrived (or
    :data:`ARRIVAL_TIMEOUT_S` passed without it); the timed POSTs."""
    total = cfg.warmup_transitions + cfg.transitions
    first_s = int(time.time()) - EVENT_MARGIN_S - total * EVENT_STEP_S
    rng = random.Random(SEED)
    timed = []
    for i in range(total):
        high = i % 2 == 0
        event_us = (first_s + i * EVENT_STEP_S) * 1_000_000
        body = json.dumps({"readings": [{
            "feeder_id": feeder_id, "time": iso(event_us), "channel": TORQUE_CHANNEL,
            "value": HIGH_NM if high else LOW_NM, "source": "http"}]}).encode()
        post_s = time.time()
        response = client.post("/v1/readings", content=body)
        response_s = time.time()
        answer = checked(response)
        if answer["stored"] != 1:
            raise RuntimeError(f"transition {i}: POST /v1/readings answered {answer}")
        if receiver.wait_for(event_us, ARRIVAL_TIMEOUT_S) is None:
            print(f"  transition {i} ({iso(event_us)}): no webhook within "
                  f"{ARRIVAL_TIMEOUT_S:g} s", flush=True)
        if i >= cfg.warmup_transitions:
            timed.append(Posted("activated" if high else "returned_to_normal", event_us,
                                post_s, response_s))
        time.sleep(rng.uniform(0.0, POLL_S))  # a random phase of the poll loop for the next
    return timed


def delivery_log(client: httpx.Client,
                 webhook_id: int) -> dict[str, tuple[float, float | None, int]]:
    """The newest 1,000 messages by webhook-id: (enqueued, first attempt sent, attempts)."""
    rows = checked(client.get(f"/v1/webhooks/{webhook_id}/deliveries",
                              params={"limit": 1000}))
    out = {}
    for row in rows:
        attempts = row["attempt_log"]
        sent = dt.datetime.fromisoformat(attempts[0]["sent_at"]).timestamp() if attempts else None
        out[str(row["message_id"])] = (dt.datetime.fromisoformat(row["created_at"]).timestamp(),
                                       sent, int(row["attempts"]))
    return out


def run_latency(engine: str, url: str, data_dir: Path, cfg: Config,
                env: dict[str, str] | None = None) -> LatencyResult:
    with Receiver() as receiver, \
            demo_servers(ServerSpec(url, data_dir, "latency", alarms=True,
                                    env=env or {})) as (srv,), \
            client_for(srv) as client:
        feeder_id, webhook_id, rated, limit = configure_latency(client, receiver)
        posted = drive_transitions(client, receiver, feeder_id, cfg)
        time.sleep(LATE_GRACE_S)  # a late webhook still counts, with its real latency
        log = delivery_log(client, webhook_id)
        received = receiver.requests
        arrivals = dict(receiver.arrivals)
        if receiver.bad:
            raise RuntimeError(f"{engine}: unreadable webhook bodies: {receiver.bad[:3]}")
    samples, lost, wrong, retried = [], [], [], 0
    for p in posted:
        arrival = arrivals.get(p.event_us)
        if arrival is None:
            lost.append(iso(p.event_us))
            continue
        if arrival.transition != p.expected:
            wrong.append(f"{iso(p.event_us)}: {arrival.transition} (expected {p.expected})")
        enqueued, sent, attempts = log.get(arrival.message_id, (None, None, 0))
        retried += attempts > 1
        samples.append(Sample(arrival.transition, p.post_s, p.response_s, arrival.at_s,
                              enqueued, sent))
    return LatencyResult(engine, samples, len(posted), lost, wrong, rated, limit, received,
                         retried)


# ------------------------------------------------------------------------------ ingest


def count_rows(url: str, table: Any, where: Any = None) -> int:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            query = select(func.count()).select_from(table)
            if where is not None:
                query = query.where(where)
            return int(conn.execute(query).scalar_one())
    finally:
        engine.dispose()


def run_ingest(engine: str, urls: tuple[str, str], data_dirs: tuple[Path, Path],
               cfg: Config) -> IngestResult:
    """Alternate batches between an alarms-on and an alarms-off server (both on ``engine``)."""
    total = WARMUP_BATCHES + cfg.batches
    seconds: dict[bool, list[float]] = {True: [], False: []}
    with demo_servers(ServerSpec(urls[0], data_dirs[0], "alarms-on", alarms=True),
                      ServerSpec(urls[1], data_dirs[1], "alarms-off", alarms=False)) as (on, off), \
            client_for(on) as on_client, client_for(off) as off_client:
        clients = {True: on_client, False: off_client}
        feeders = {a: int(demo_feeder(c)["id"]) for a, c in clients.items()}
        bodies = {a: http_bodies(feeders[a], total) for a in clients}
        for b in range(total):
            for alarms in ((True, False) if b % 2 == 0 else (False, True)):
                elapsed = post_batch(clients[alarms], bodies[alarms][b])
                if b >= WARMUP_BATCHES:
                    seconds[alarms].append(elapsed)
    expected = total * BATCH
    for alarms, url in zip((True, False), urls, strict=True):
        stored = count_rows(url, ReadingRow, ReadingRow.feeder_id == feeders[alarms])
        if stored != expected:
            raise RuntimeError(f"{engine}: alarms {alarms}: stored {stored}, expected {expected}")
        fired = count_rows(url, JournalRow, ~JournalRow.rule.like("dq_stale_%"))
        queued = count_rows(url, OutboxRow)
        if fired or queued:
            raise RuntimeError(f"{engine}: alarms {alarms}: {fired} journal entries and "
                               f"{queued} webhook messages; normal operation must fire nothing")
    state_rows = count_rows(urls[0], RuleStateRow)
    if count_rows(urls[1], RuleStateRow):
        raise RuntimeError(f"{engine}: the alarms-off server evaluated rules")
    measured = cfg.batches * BATCH
    return IngestResult(engine, IngestRun(measured, seconds[True]),
                        IngestRun(measured, seconds[False]), state_rows)


# ------------------------------------------------------------------------------ engines


def postgres_version() -> str:
    with psycopg.connect(PG_ADMIN_DSN, connect_timeout=5) as conn:
        info = conn.info.server_version
    return f"PostgreSQL {info // 10_000}.{info % 10_000}"


def run(cfg: Config) -> list[EngineResult]:
    results = []
    with tempfile.TemporaryDirectory(prefix="plugwatch-alarm-bench-") as tmp:
        root = Path(tmp)
        sqlite = EngineResult("sqlite", f"SQLite {sqlite3.sqlite_version}")
        results.append(sqlite)
        print(f"sqlite: latency over {cfg.transitions} transitions ...", flush=True)
        sqlite.latency = run_latency("sqlite", f"sqlite:///{root / 'lat' / 'plugwatch.db'}",
                                     root / "lat", cfg)
        print(f"sqlite: ingest, alarms on / off, {cfg.batches} × {BATCH} readings ...",
              flush=True)
        dirs = (root / "on", root / "off")
        sqlite.ingest = run_ingest("sqlite", (f"sqlite:///{dirs[0] / 'plugwatch.db'}",
                                              f"sqlite:///{dirs[1] / 'plugwatch.db'}"), dirs, cfg)

        pg = EngineResult("postgresql", postgres_version())
        results.append(pg)
        print(f"postgresql: latency over {cfg.transitions} transitions ...", flush=True)
        with postgres_database() as url:
            pg.latency = run_latency("postgresql", url, root / "pg-lat", cfg)
        print(f"postgresql: ingest, alarms on / off, {cfg.batches} × {BATCH} readings ...",
              flush=True)
        with postgres_database() as on_url, postgres_database() as off_url:
            pg.ingest = run_ingest("postgresql", (on_url, off_url),
                                   (root / "pg-on", root / "pg-off"), cfg)
    return results


# ------------------------------------------------------------------------------ output


def git_revision() -> str:
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=REPO_ROOT,
                             capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def latency_rows(r: LatencyResult) -> list[tuple[str, str, Stats]]:
    return [("webhook_latency", "reading committed → webhook arrived (primary)", r.latency),
            ("response_to_dispatch", "  of which: response → dispatcher sends", r.to_send),
            ("dispatch_to_arrival", "  of which: dispatcher sends → arrived", r.on_wire),
            ("post_roundtrip", "POST /v1/readings round trip (1 reading)", r.post),
            ("enqueue_to_response", "outbox row written → response arrived",
             r.enqueue_to_response)]


def print_table(results: list[EngineResult]) -> None:
    print(f"\n{'engine':<11} {'latency':<46} {'n':>5} {'p50 ms':>8} {'p90 ms':>8} "
          f"{'p99 ms':>8} {'max ms':>8}")
    for e in results:
        if e.latency is None:
            continue
        for _, label, s in latency_rows(e.latency):
            print(f"{e.engine:<11} {label:<46} {s.count:>5} {s.p(50):>8.1f} {s.p(90):>8.1f} "
                  f"{s.p(99):>8.1f} {s.max:>8.1f}")
        r = e.latency
        print(f"{e.engine:<11} {'timed POSTs; webhooks lost; wrong transition':<46} "
              f"{r.posted:>5} {len(r.lost):>8} {len(r.wrong):>8}   p99 with lost as ∞: "
              f"{ms(r.p_with_lost(99))}")
    print(f"\n{'engine':<11} {'ingest':<14} {'readings':>9} {'s':>7} {'per s':>9} "
          f"{'p50 ms':>8} {'p99 ms':>8} {'on/off':>7}")
    for e in results:
        if e.ingest is None:
            continue
        i = e.ingest
        for label, timed, ratio in (("alarms on", i.on, f"{i.ratio:.3f}"),
                                    ("alarms off", i.off, "")):
            print(f"{e.engine:<11} {label:<14} {timed.readings:>9,} {timed.total_s:>7.2f} "
                  f"{timed.rate:>9,.0f} {timed.batch.p(50):>8.1f} {timed.batch.p(99):>8.1f} "
                  f"{ratio:>7}")


CSV_FIELDS = ("engine", "measurement", "count", "p50_ms", "p90_ms", "p99_ms", "max_ms",
              "mean_ms", "posted", "lost", "p99_lost_as_inf_ms", "seconds", "readings_per_s",
              "ratio_on_off", "target", "met")


def write_csv(results: list[EngineResult], path: Path) -> None:
    with path.open("w", newline="") as handle:
        out = csv.writer(handle)
        out.writerow(CSV_FIELDS)
        for e in results:
            if e.latency is not None:
                r = e.latency
                for name, _, s in latency_rows(r):
                    primary = name == "webhook_latency"
                    extra = ([r.posted, len(r.lost), f"{r.p_with_lost(99):.3f}"] if primary
                             else ["", "", ""])
                    out.writerow([e.engine, name, s.count, f"{s.p(50):.3f}", f"{s.p(90):.3f}",
                                  f"{s.p(99):.3f}", f"{s.max:.3f}", f"{s.mean:.3f}", *extra,
                                  "", "", "", f"p99<{TARGET_P99_MS:g}ms" if primary else "",
                                  str(latency_met(r)).lower() if primary else ""])
            if e.ingest is not None:
                i = e.ingest
                for name, timed, primary in (("ingest_alarms_on", i.on, True),
                                             ("ingest_alarms_off", i.off, False)):
                    b = timed.batch
                    out.writerow([e.engine, name, timed.readings, f"{b.p(50):.3f}",
                                  f"{b.p(90):.3f}", f"{b.p(99):.3f}", f"{b.max:.3f}",
                                  f"{b.mean:.3f}", "", "", "", f"{timed.total_s:.4f}",
                                  f"{timed.rate:.1f}",
                                  f"{i.ratio:.4f}" if primary else "",
                                  f"ratio>={TARGET_RATIO:g}" if primary else "",
                                  str(i.ratio >= TARGET_RATIO).lower() if primary else ""])


def ms(value: float) -> str:
    """A duration [ms] for people; infinite when more than 1 % of the webhooks were lost."""
    return f"{value:.1f} ms" if math.isfinite(value) else "∞ (over 1 % lost)"


def latency_met(r: LatencyResult) -> bool:
    """p99 under the budget over every timed POST (a lost webhook as infinitely late)"""
    return r.p_with_lost(99) < TARGET_P99_MS and not r.wrong


def verdict(met: bool) -> str:
    return "**met**" if met else "**NOT met**"


def write_markdown(results: list[EngineResult], cfg: Config, started: dt.datetime,
                   path: Path) -> None:
    command = "python bench/alarm_bench.py" + (" --quick" if cfg.quick else "")
    rule = DEFAULT_RULES[RULE]
    first = next((e.latency for e in results if e.latency is not None), None)
    limit_text = (f"{rule.limit:g} × {first.rated_torque_nm:g} N·m = {first.limit_nm:g} N·m"
                  if first else f"{rule.limit:g} × the rated screw torque")
    lines = [
        "# Alarm benchmark: reading committed → webhook sent, ingest with alarms on / off",
        "",
        "Generated by `bench/alarm_bench.py`; every figure is from one run on the machine "
        "below, and every ratio compares figures measured in that same run.",
        "",
        f"- Date: {started:%Y-%m-%d %H:%M} UTC; run: `{command}`; source: `{git_revision()}`",
        f"- Machine: {platform.platform()}, {platform.machine()}, os.cpu_count() = "
        f"{os.cpu_count()} (benchmark client, webhook receiver, servers and databases share "
        "these CPUs)",
        f"- Python {platform.python_version()}, SQLAlchemy {sqlalchemy.__version__}, psycopg "
        f"{psycopg.__version__}, FastAPI {fastapi.__version__}, pydantic {pydantic.__version__}, "
        f"httpx {httpx.__version__}, {http_stack()}",
        "- Databases: " + ", ".join(f"{e.engine}: {e.version}" for e in results),
        "",
        "## How it was measured",
        "",
        "- Servers: subprocesses `python -m cli serve --demo --simulate none --host "
        "127.0.0.1 --port <free>` (`plugwatch serve --demo`: seeds the demo feeder and prints "
        "an admin key, which authenticates every request; `--simulate none` leaves out the "
        "simulated plant, whose live readings would move the demo feeder's event clock past "
        "the benchmark's). Every `PLUGWATCH_*` variable is removed from the environment but "
        "`PLUGWATCH_DATABASE_URL`, `PLUGWATCH_DATA_DIR`, `PLUGWATCH_ALARMS_ENABLED` and "
        "`PLUGWATCH_WEBHOOK_ALLOW_PRIVATE=127.0.0.1` (the receiver is on loopback), so the "
        "webhook dispatcher is the default one, in-process (`dispatch_in_serve`), woken by each "
        f"outbox commit and polling every {POLL_S:g} s as the fallback. SQLite: a file per "
        "server in a temporary directory; "
        "PostgreSQL: a fresh database per server on 127.0.0.1:5432, dropped afterwards. Each "
        "is migrated with `service.db.upgrade` first.",
        f"- Latency: a webhook receiver (`http.server.ThreadingHTTPServer`, HTTP/1.1 keep-alive, "
        "answers 200) runs as a thread of the benchmark process on 127.0.0.1 and records "
        "`time.time()` when a request's headers have been read. `POST /v1/webhooks` subscribes "
        f"it (format `plugwatch`, filters: the demo feeder, rule `{RULE}`); `PATCH "
        f"/v1/feeders/{{id}}` sets `bands.rules.{RULE}` to on- and off-delay 0, so each "
        f"crossing is one transition. Limit: {limit_text}, deadband {rule.deadband:.0%}. Then "
        f"{cfg.warmup_transitions} warm-up and {cfg.transitions:,} timed transitions: each a "
        f"`POST /v1/readings` of one `{TORQUE_CHANNEL}` reading, {HIGH_NM:g} N·m (crosses: "
        f"`activated`) and {LOW_NM:g} N·m (back below the limit less the deadband: "
        "`returned_to_normal`) alternately, never acknowledged, event times "
        f"{EVENT_STEP_S} s apart ending at least {EVENT_MARGIN_S} s before the run's start. "
        "Every response is checked (1 stored) and every webhook (its transition is the "
        "expected one). The next POST waits for the webhook, then sleeps a uniformly random "
        f"0–{POLL_S * 1e3:g} ms (seeded), so transitions fall at random phases of the "
        "dispatcher's poll loop.",
        "- A transition's latency is the webhook's arrival at the receiver minus the arrival "
        "of the POST's response, both `time.time()` in the benchmark process. The service "
        "commits the batch — readings, alarm row, journal entry and outbox message, one "
        "transaction — before it sends the response, so the commit happened before the "
        "response arrived and the figure understates \"committed → webhook sent\" by the "
        "response's way back (serialisation and loopback, well under a millisecond to a few "
        "milliseconds; see the POST round trip) and overstates it by the request's transfer "
        "to the receiver (loopback). The breakdown rows use the server's own records from "
        "`GET /v1/webhooks/{id}/deliveries` (same machine, same clock): `created_at` (the "
        "outbox row, written inside the transaction before the commit) and the first "
        "attempt's `sent_at` (the dispatcher's clock just before it sends).",
        f"- Ingest: per engine, two servers run at once on their own fresh databases, one with "
        "`PLUGWATCH_ALARMS_ENABLED=true` (the alarm engine evaluates every reading in the "
        "batch's transaction), one with `false`. "
        f"{WARMUP_BATCHES} warm-up and {cfg.batches} timed batches of {BATCH:,} readings go to "
        "each, alternately batch by batch (on, off; then off, on; ...), through one "
        "keep-alive `httpx.Client` per server, JSON serialised before timing; a batch's time "
        "runs from sending to reading the response (checked: all stored, no duplicates). The "
        "readings are `bench/ingest_bench.py`'s: the demo feeder in normal operation, "
        f"interleaving {', '.join(CHANNELS)} 1 ms apart, nominal ± {JITTER:.1%} "
        f"({', '.join(f'{k} {v:g}' for k, v in NOMINAL.items())}). Checked afterwards: every "
        "reading stored, no journal entry and no webhook message on either database (nothing "
        "fired), a `rule_state` row only on the alarms-on one. The rate is readings over the "
        "sum of the timed batches; the figure is on ÷ off.",
        "- Percentiles interpolate linearly between order statistics.",
        "",
        "## Results",
        "",
        "### Reading committed → webhook request sent",
        "",
        "| engine | measure | transitions | p50 [ms] | p90 [ms] | p99 [ms] | max [ms] | "
        "mean [ms] |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for e in results:
        if e.latency is None:
            continue
        for name, label, s in latency_rows(e.latency):
            text = label.strip()
            if name == "webhook_latency":
                text = f"**{text}**"
            lines.append(f"| {e.engine} | {text} | {s.count:,} | {s.p(50):.1f} | "
                         f"{s.p(90):.1f} | {s.p(99):.1f} | {s.max:.1f} | {s.mean:.1f} |")
    lines += [""]
    for e in results:
        if e.latency is None:
            continue
        r = e.latency
        shown = ", ".join(r.lost[:10]) + (" ..." if len(r.lost) > 10 else "")
        lines.append(f"- {e.engine}: {r.posted:,} timed POSTs, {len(r.samples):,} webhooks "
                     f"arrived, **{len(r.lost)} lost** (no webhook within "
                     f"{ARRIVAL_TIMEOUT_S:g} s, nor by {LATE_GRACE_S:g} s after the last "
                     f"POST), {len(r.wrong)} with an unexpected transition, {r.retried} needed "
                     f"a retry; {r.webhooks_received:,} webhook requests received in all "
                     "(warm-up included); p99 with the lost ones as infinitely late: "
                     f"{ms(r.p_with_lost(99))}." + (f" Lost (event times): {shown}."
                                                        if r.lost else ""))
    if any(e.latency is not None and e.latency.lost for e in results):
        lines += ["", LOST_NOTE]
    lines += [
        "", "### Ingest with alarm evaluation on and off", "",
        "| engine | alarms | readings | time [s] | readings/s | batch p50 [ms] | "
        "batch p99 [ms] | on / off |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for e in results:
        if e.ingest is None:
            continue
        i = e.ingest
        for label, timed, ratio in (("on", i.on, f"{i.ratio:.3f}"), ("off", i.off, "")):
            lines.append(f"| {e.engine} | {label} | {timed.readings:,} | {timed.total_s:.2f} | "
                         f"{timed.rate:,.0f} | {timed.batch.p(50):.1f} | "
                         f"{timed.batch.p(99):.1f} | {ratio} |")
    lines += ["", "## Targets", ""]
    for e in results:
        if e.latency is not None:
            p99 = e.latency.latency.p(99)
            r = e.latency
            lost = (f"; {len(r.lost)} of {r.posted:,} transitions lost, so over all of them "
                    f"p99 is {ms(r.p_with_lost(99))}" if r.lost else "")
            lines.append(f"- {e.engine}, committed → webhook sent p99 < {TARGET_P99_MS:g} ms "
                         f"with the default dispatcher: {verdict(latency_met(r))} — p99 "
                         f"{p99:.1f} ms over the {len(r.samples):,} delivered, "
                         f"{p99 / TARGET_P99_MS:.2f}× the budget (p50 {r.latency.p(50):.1f} "
                         f"ms){lost}.")
        if e.ingest is not None:
            i = e.ingest
            lines.append(f"- {e.engine}, ingest with alarms on ≥ {TARGET_RATIO:.0%} of the rate "
                         f"with them off: {verdict(i.ratio >= TARGET_RATIO)} — "
                         f"{i.on.rate:,.0f} against {i.off.rate:,.0f} readings/s, ratio "
                         f"{i.ratio:.3f}, {i.ratio / TARGET_RATIO:.2f}× the target ratio.")
    for e in results:
        lines += [f"- {e.engine}: {note}" for note in e.notes]
    if cfg.quick:
        lines += ["", "*Quick run (smoke test): too few transitions and batches for stable "
                  "figures.*"]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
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
