"""Cluster benchmark: HTTP ingest throughput of ``plugwatch serve`` with one worker and with two
(``--workers 2``) on PostgreSQL, alarms on, the client on the same machine.

Two servers run at once, each on its own fresh database: ``plugwatch serve --demo --simulate
none`` and the same with ``--workers 2``; each gets :data:`FEEDERS` copies of the demo feeder.
Two loads, each posted to both servers alternately, round by round, so drift of the machine (2
cores shared with other work) hits both alike:

- *bulk*: one client thread per feeder, each posting batches of 5,000 readings of its feeder
  (the normal-operation readings of ``bench/ingest_bench.py``: no alarm fires);
- *plant*: :data:`PLANT_CLIENTS` client threads, each posting for its own feeders batches of
  :data:`PLANT_BATCH` readings, one second of one feeder at 6 channels × 10 Hz, the shape a plant
  sends (an adapter batches a second per feeder).

The rate is readings stored / wall time of the rounds (every answer checked: all stored, none a
duplicate); the plant load's batches/s is, at one batch per feeder-second, the number of such
feeders the server sustains. Writes ``cluster_bench.csv`` and ``.md`` to ``--out``::

    python bench/cluster_bench.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import os
import platform
import re
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/cluster_bench.py``
    sys.path.insert(0, str(REPO_ROOT))


import psycopg  # noqa: E402

from bench.alarm_bench import (  # noqa: E402
    Server,
    ServerSpec,
    checked,
    client_for,
    demo_feeder,
    demo_servers,
    git_revision,
    postgres_version,
)
from bench.ingest_bench import (  # noqa: E402
    CHANNELS,
    START,
    postgres_database,
    reading_value,
)
from service.api.readings_body import readings_body  # noqa: E402
from service.runtime import build_runtime  # noqa: E402
from service.settings import Settings  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
STEM = "cluster_bench"
FEEDERS = 4
"""Feeders of the bulk load, one client thread each"""
BULK_BATCH = 5_000
PLANT_FEEDERS = 24
PLANT_CLIENTS = 6
PLANT_CHANNELS = len(CHANNELS)
PLANT_HZ = 10
PLANT_BATCH = PLANT_CHANNELS * PLANT_HZ
"""Readings of one feeder-second: 5 channels × 10 Hz"""
STEP_US = 1_000
PLANT_OFFSET = 100_000_000
"""The plant load's first reading index: after every reading of the bulk load"""


@dataclass(frozen=True)
class Load:
    name: str
    rounds: int
    batches_per_client: int
    """Batches each client thread posts per round"""


@dataclass
class Measured:
    readings: int = 0
    batches: int = 0
    seconds: float = 0.0
    latencies_s: list[float] = field(default_factory=list)

    @property
    def rate(self) -> float:
        return self.readings / self.seconds

    @property
    def batch_rate(self) -> float:
        return self.batches / self.seconds

    def p(self, q: float) -> float:
        ordered = sorted(self.latencies_s)
        return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))] * 1e3


def body(feeder_id: int, first: int, size: int) -> bytes:
    """Readings ``first`` … ``first + size - 1`` of a feeder's run: the channels by turns,
    each near its nominal value (no alarm fires), a new time for each round of channels."""
    readings = []
    for g in range(first, first + size):
        moment = START + dt.timedelta(microseconds=(g // len(CHANNELS)) * STEP_US)
        readings.append({"feeder_id": feeder_id, "channel": CHANNELS[g % len(CHANNELS)],
                         "time": moment.isoformat(timespec="milliseconds").replace("+00:00",
                                                                                    "Z"),
                         "value": reading_value(g), "source": "http"})
    return json.dumps({"readings": readings}).encode()


def feeders(server: Server, count: int) -> list[int]:
    with client_for(server) as http:
        demo = demo_feeder(http)
        ids = [int(demo["id"])]
        for n in range(count - 1):
            made = checked(http.post("/v1/feeders", json={
                "name": f"bench feeder {n}", "geometry": demo["geometry"],
                "drive": demo["drive"]}), 201)
            ids.append(int(made["id"]))
        return ids


def post(server: Server, bodies: list[bytes], size: int) -> list[float]:
    out = []
    with client_for(server) as http:
        for content in bodies:
            started = time.perf_counter()
            answer = checked(http.post("/v1/readings", content=content))
            out.append(time.perf_counter() - started)
            if answer["stored"] != size or answer["duplicates"]:
                raise RuntimeError(f"stored {answer['stored']} of {size}")
    return out


def work(load: Load, feeder_ids: list[int]) -> list[list[list[bytes]]]:
    """Per round, per client thread, its bodies (built before anything is timed)."""
    size = size_of(load)
    base = 0 if load.name == "bulk" else PLANT_OFFSET  # the bulk load's feeders take part too
    if load.name == "bulk":
        owners = [[f] for f in feeder_ids]
    else:
        owners = [feeder_ids[c::PLANT_CLIENTS] for c in range(PLANT_CLIENTS)]
    rounds = []
    for r in range(load.rounds):
        per_client = []
        for mine in owners:
            bodies = [body(mine[b % len(mine)], base + (r * load.batches_per_client
                                                         + b // len(mine)) * size, size)
                      for b in range(load.batches_per_client)]
            per_client.append(bodies)
        rounds.append(per_client)
    return rounds


ROUND_TRIP_BATCHES = 20
"""In-process plant batches whose statements :func:`round_trips` counts"""
ROUND_TRIP_OFFSET = 200_000_000
"""Their first reading index: after every reading of both loads"""


def round_trips(url: str, data_dir: Path, feeder_id: int) -> tuple[Counter[str], int]:
    """What one plant batch (one feeder-second, through the service's own pipeline in this
    process, as a worker runs it) sends PostgreSQL, counted at the driver: each psycopg
    ``execute``, ``COPY`` and commit, by its verb and first table or function; and the batches
    counted. The first batch, which reads the feeder's kept context, is left out."""
    seen: Counter[str] = Counter()
    execute, copy, commit = psycopg.Cursor.execute, psycopg.Cursor.copy, psycopg.Connection.commit

    def counted_execute(cursor: Any, query: Any, *args: Any, **kwargs: Any) -> Any:
        seen[statement_label(query)] += 1
        return execute(cursor, query, *args, **kwargs)

    def counted_copy(cursor: Any, statement: Any, *args: Any, **kwargs: Any) -> Any:
        seen[statement_label(statement)] += 1
        return copy(cursor, statement, *args, **kwargs)

    def counted_commit(connection: Any) -> None:
        seen["COMMIT"] += 1
        commit(connection)

    runtime = build_runtime(Settings(database_url=url, data_dir=data_dir))
    bodies = [body(feeder_id, ROUND_TRIP_OFFSET + b * PLANT_BATCH, PLANT_BATCH)
              for b in range(ROUND_TRIP_BATCHES + 1)]
    counters = [(psycopg.Cursor, "execute", counted_execute),
                (psycopg.Cursor, "copy", counted_copy),
                (psycopg.Connection, "commit", counted_commit)]
    originals = [(owner, name, getattr(owner, name)) for owner, name, _ in counters]
    try:
        runtime.pipeline.ingest(readings_body(bodies[0], "application/json"))
        for owner, name, function in counters:
            setattr(owner, name, function)
        for content in bodies[1:]:
            runtime.pipeline.ingest(readings_body(content, "application/json"))
    finally:
        for owner, name, function in originals:
            setattr(owner, name, function)
        runtime.close()
    return seen, ROUND_TRIP_BATCHES


def statement_label(query: Any) -> str:
    """A statement's verb and the first table or function it names: ``SELECT rule_state``.

    >>> statement_label("SELECT state FROM rule_state WHERE feeder_id = %s FOR UPDATE")
    'SELECT rule_state'
    >>> statement_label("SELECT plugwatch_merge_rollups(%s::integer[])")
    'SELECT plugwatch_merge_rollups'
    >>> statement_label(";")
    "; (the pool's ping of a connection it hands out)"
    """
    text = query.decode() if isinstance(query, bytes) else str(query)
    if text.strip() == ";":
        return "; (the pool's ping of a connection it hands out)"
    words = text.split()
    verb = words[0].upper() if words else "?"
    named = re.search(r"\b(?:FROM|INTO|UPDATE|COPY|TABLE)\s+([a-z_][a-z0-9_]*)", text,
                      re.IGNORECASE)
    if named is None and verb == "SELECT":
        named = re.match(r"SELECT\s+([a-z_][a-z0-9_]*)\(", text, re.IGNORECASE)
    return f"{verb} {named.group(1)}" if named else verb


def size_of(load: Load) -> int:
    return BULK_BATCH if load.name == "bulk" else PLANT_BATCH


def run_load(load: Load, servers: dict[str, Server],
             ids: dict[str, list[int]]) -> dict[str, Measured]:
    plans = {label: work(load, ids[label]) for label in servers}
    measured = {label: Measured() for label in servers}
    for r in range(load.rounds):
        for label, server in servers.items():
            per_client = plans[label][r]
            started = time.perf_counter()
            with ThreadPoolExecutor(len(per_client)) as pool:
                times = list(pool.map(lambda b, s=server: post(s, b, size_of(load)), per_client))
            elapsed = time.perf_counter() - started
            if r == 0:
                continue  # warm-up round
            m = measured[label]
            m.seconds += elapsed
            m.batches += sum(len(t) for t in times)
            m.readings += sum(len(t) for t in times) * size_of(load)
            m.latencies_s += [x for t in times for x in t]
    return measured


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    loads = [Load("bulk", 3 if args.quick else 6, 2),
             Load("plant", 3 if args.quick else 6, 40 if args.quick else 60)]
    started = dt.datetime.now(dt.UTC)
    load_before = os.getloadavg()[0]
    results: dict[str, dict[str, Measured]] = {}
    with tempfile.TemporaryDirectory(prefix="plugwatch-cluster-bench-") as tmp, \
            postgres_database() as one_url, postgres_database() as two_url:
        root = Path(tmp)
        specs = [ServerSpec(one_url, root / "one", "one", alarms=True, workers=1),
                 ServerSpec(two_url, root / "two", "two", alarms=True, workers=2)]
        with demo_servers(*specs) as (one, two):
            servers = {"1 worker": one, "2 workers": two}
            time.sleep(2.0)  # the second worker of the cluster starts after the first answers
            ids = {label: feeders(s, max(FEEDERS, PLANT_FEEDERS)) for label, s in servers.items()}
            for load in loads:
                print(f"{load.name}: {load.rounds} rounds ...", flush=True)
                chosen = {label: v[:FEEDERS] if load.name == "bulk" else v
                          for label, v in ids.items()}
                results[load.name] = run_load(load, servers, chosen)
        trips = round_trips(one_url, root / "trips", ids["1 worker"][-1])
    write(results, args.out, started, loads, (load_before, os.getloadavg()[0]), trips)
    for line in lines(results):
        print(line)
    return 0


HEADER = ["load", "server", "batch [readings]", "clients", "batches", "readings/s", "batches/s",
          "p50 [ms]", "p99 [ms]"]


def rows(results: dict[str, dict[str, Measured]]) -> list[list[str]]:
    out = []
    for load, by_server in results.items():
        clients = FEEDERS if load == "bulk" else PLANT_CLIENTS
        size = BULK_BATCH if load == "bulk" else PLANT_BATCH
        for label, m in by_server.items():
            out.append([load, label, str(size), str(clients), str(m.batches), f"{m.rate:,.0f}",
                        f"{m.batch_rate:,.0f}", f"{m.p(50):.1f}", f"{m.p(99):.1f}"])
    return out


def lines(results: dict[str, dict[str, Measured]]) -> list[str]:
    out = []
    for load, by_server in results.items():
        one, two = by_server["1 worker"], by_server["2 workers"]
        out.append(f"- {load}: 2 workers / 1 worker = {two.rate / one.rate:.2f} "
                   f"({two.rate:,.0f} against {one.rate:,.0f} readings/s)")
    return out


def write(results: dict[str, dict[str, Measured]], out: Path, started: dt.datetime,
          loads: list[Load], load_average: tuple[float, float],
          trips: tuple[Counter[str], int]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with (out / f"{STEM}.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(HEADER)
        writer.writerows(rows(results))
    plant_one = results["plant"]["1 worker"]
    table = ["| " + " | ".join(HEADER) + " |", "|" + " --- |" * len(HEADER)]
    table += ["| " + " | ".join(r) + " |" for r in rows(results)]
    feeders_per_worker = plant_one.batch_rate
    text = [
        "# Cluster: one worker against two on PostgreSQL", "",
        f"Run {started:%Y-%m-%d %H:%M} UTC, revision `{git_revision()}`, "
        "`python bench/cluster_bench.py`; machine: "
        f"{platform.machine()}, {os.cpu_count()} cores shared with other work (the client "
        f"threads, both servers and PostgreSQL run on them), {platform.system()} "
        f"{platform.release()}, Python {platform.python_version()}, {postgres_version()}. "
        f"Alarms on; rounds: {', '.join(f'{ld.name} {ld.rounds}' for ld in loads)} (the first "
        "of each a warm-up), alternating between the servers. Method: the module docstring "
        "of `bench/cluster_bench.py`.", "",
        f"Load average (1 min) of the machine: {load_average[0]:.1f} at the start, "
        f"{load_average[1]:.1f} at the end, on {os.cpu_count()} cores.", "",
        *table, "", *lines(results), "",
        "A second worker adds throughput only where a core is idle: on these two cores the "
        "client, PostgreSQL and the other server take most of the CPU time (the load "
        "average above), so what two workers gain here is a floor, not what a plant's "
        "server with the clients elsewhere would see. "
        "uvicorn's workers share one listening socket, so the kernel spreads connections, "
        "not requests: a client's keep-alive connection stays with the worker that accepted "
        "it (6 client connections in a check on this machine split their CPU time 3:1 "
        "between the two workers), so many concurrent connections spread best. "
        "Measure on the plant's own machine, with the "
        "client elsewhere, before sizing by worker count; what the figures here do show is "
        "that nothing is lost, doubled or deadlocked with two workers (tests/test_cluster.py) "
        "and what one batch costs.", "",
        "## Sizing on paper", "",
        f"One worker sustained {feeders_per_worker:,.0f} batches/s of {PLANT_BATCH} readings "
        f"(one feeder-second at {PLANT_CHANNELS} channels × {PLANT_HZ} Hz) here, sharing its "
        "two cores with the client, PostgreSQL and the other server; a batch costs a request, "
        "a transaction and the feeder's rule-state lock whatever its size, so a plant's "
        "load is counted in batches per second, not readings: one worker core sustains about "
        f"{feeders_per_worker:,.0f} feeders × {PLANT_CHANNELS} channels × {PLANT_HZ} Hz "
        f"({plant_one.rate:,.0f} readings/s) sent as one batch per feeder per second; batching "
        "longer (5 s per feeder) moves it towards the bulk rate. Plan on half of it (headroom "
        "for catch-up after an outage, replays and queries), and one worker per core beside "
        "PostgreSQL's own. A feeder's evaluation is serialised on its rule-state row, so "
        "one feeder never goes faster than one worker; a cluster scales with feeders.", "",
        "Where a small batch's time goes: its statements, each a round trip to PostgreSQL, "
        "counted at the driver over "
        f"{trips[1]} in-process batches of one feeder-second (the service's own pipeline, "
        "alarms on, after the feeder's first batch): "
        f"{sum(trips[0].values()) / trips[1]:.1f} per batch — "
        + ", ".join(f"{label} {n / trips[1]:g}" for label, n in trips[0].most_common())
        + ". The readings themselves cost little; a plant's adapters can batch 5 s per feeder "
        "instead of 1 s.", "",
    ]
    (out / f"{STEM}.md").write_text("\n".join(text))


if __name__ == "__main__":
    raise SystemExit(main())
