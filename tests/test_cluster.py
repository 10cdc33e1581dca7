"""Several workers on one PostgreSQL database: a real ``plugwatch serve --workers 2`` and client
threads posting at once, for one feeder and for several. Nothing acknowledged is lost or stored
twice, no alarm transition is lost or duplicated, nothing answers 5xx or deadlocks; with each
feeder's readings in time order the journal is the one a single worker writes; one worker leads
the cluster and another takes over when it dies. And ``--workers`` > 1 is refused on SQLite."""

from __future__ import annotations

import functools
import itertools
import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import psycopg
import pytest

from served import Served, database, run_cli, served
from service.alarms.rules import DEFAULT_RULES
from service.background import Background
from service.db import upgrade
from service.leadership import CANDIDATE_RETRY_S
from service.runtime import build_runtime
from service.settings import Settings

RULE = "seizure_torque_high"
COMPARED_RULES = ("seizure_torque_high", "seizure_torque_high_high")
"""Rules judged on screw torque alone, in event time (the wall-clock staleness rules are
judged when the tick runs, so they are left out of the journal comparison)"""
BATCHES = 40
READINGS_PER_BATCH = 25
STEP_US = 100_000
LEADS = re.compile(r"process (\d+) leads the cluster")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    folder = tmp_path_factory.mktemp("cluster")
    with database("postgresql", folder) as url, \
            served(url, folder, workers=2, webhook_allow_private="127.0.0.1") as server:
        yield server


@pytest.fixture(scope="module")
def single(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    folder = tmp_path_factory.mktemp("single")
    with database("postgresql", folder) as url, \
            served(url, folder, workers=1, webhook_allow_private="127.0.0.1") as server:
        yield server


def client(server: Served) -> httpx.Client:
    return httpx.Client(base_url=server.base, headers=server.admin, timeout=60)


def new_feeder(server: Served, name: str) -> int:
    """A feeder like the demo one whose torque rule has no delays, with a webhook on it."""
    with client(server) as http:
        demo = http.get("/v1/feeders/1").json()
        bands = {"rules": {RULE: {"on_delay_s": 0, "off_delay_s": 0}}}
        created = http.post("/v1/feeders", json={
            "name": name, "geometry": demo["geometry"], "drive": demo["drive"], "bands": bands})
        assert created.status_code == 201, created.text
        feeder_id = int(created.json()["id"])
        hook = http.post("/v1/webhooks", json={"url": "http://127.0.0.1:9/hook",
                                              "filters": {"feeder_ids": [feeder_id]}})
        assert hook.status_code == 201, hook.text
        return feeder_id


def stream(feeder_id: int, start_us: int, each: bool = False) -> list[list[dict[str, Any]]]:
    """Batches of screw torque in time order, high and low by turns, so the torque rule
    changes at every batch; ``each``: every batch high, then low (whichever batch is judged
    first, the alarm comes and goes in it)."""
    rated = 2185.0
    limit = DEFAULT_RULES[RULE].limit * rated
    batches = []
    for b in range(BATCHES):
        high = [b % 2 == 0] * READINGS_PER_BATCH if not each else \
            [i < READINGS_PER_BATCH // 2 for i in range(READINGS_PER_BATCH)]
        batches.append([{"feeder_id": feeder_id, "channel": "screw_torque_nm",
                         "time": iso(start_us + (b * READINGS_PER_BATCH + i) * STEP_US),
                         "value": (limit * 1.1 if high[i] else limit * 0.5) + i * 0.01,
                         "source": "http"}
                        for i in range(READINGS_PER_BATCH)])
    return batches


def iso(ts_us: int) -> str:
    return datetime.fromtimestamp(ts_us / 1e6, UTC).isoformat()


def post_all(server: Served, batches: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """POST each batch in order; every answer (none may be 5xx)."""
    answers = []
    with client(server) as http:
        for batch in batches:
            response = http.post("/v1/readings", json={"readings": batch})
            assert response.status_code == 200, (response.status_code, response.text[:500])
            answers.append(response.json())
    return answers


def sql(server: Served, query: str, *args: object) -> list[tuple[Any, ...]]:
    url = server.database_url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(url) as conn:
        return conn.execute(query, args).fetchall()


def journal(server: Served, feeder_id: int) -> list[tuple[Any, ...]]:
    return sql(server, "SELECT rule, event, state, value, event_us FROM alarm_journal "
               "WHERE feeder_id = %s AND rule = ANY(%s) ORDER BY event_us, id",
               feeder_id, list(COMPARED_RULES))


def started_us() -> int:
    return (int(time.time()) - 3_600) * 1_000_000


def test_clients_posting_one_feeder_at_once_lose_and_double_nothing(cluster: Served) -> None:
    feeder_id = new_feeder(cluster, "shared feeder")
    batches = stream(feeder_id, started_us(), each=True)
    clients = 4
    shares = [[*batches[c::clients], batches[c]] for c in range(clients)]  # each re-sends one
    with ThreadPoolExecutor(clients) as pool:
        answers = [a for share in pool.map(lambda s: post_all(cluster, s), shares) for a in share]
    sent = BATCHES * READINGS_PER_BATCH
    assert sum(a["stored"] for a in answers) == sent
    assert sum(a["duplicates"] for a in answers) == clients * READINGS_PER_BATCH
    assert not any(a["conflicts"] for a in answers)
    (stored,), = sql(cluster, "SELECT count(*) FROM readings WHERE feeder_id = %s", feeder_id)
    assert stored == sent
    entries = [e for e in journal(cluster, feeder_id) if e[0] == RULE and e[1] != "chattering"]
    events = [e[1] for e in entries]
    assert events and events[0] == "activated"
    assert all(a != b for a, b in itertools.pairwise(events)), events  # no doubles
    assert len(entries) == len({(e[1], e[4]) for e in entries})
    (state, active), = sql(cluster, "SELECT state, active FROM alarms WHERE feeder_id = %s "
                           "AND rule = %s", feeder_id, RULE)
    assert (state, active) == (entries[-1][2], events[-1] == "activated")
    (messages,), = sql(cluster, "SELECT count(*) FROM outbox WHERE ordering_key = %s",
                       f"{feeder_id}:{RULE}")
    assert messages == len(entries)  # one webhook message per transition, none lost
    assert len(entries) <= 2 * BATCHES  # a batch that came late is stored, never judged


def test_feeders_in_time_order_get_the_journal_of_one_worker(cluster: Served,
                                                             single: Served) -> None:
    names = [f"parallel feeder {n}" for n in range(3)]
    start = started_us()
    runs: dict[str, dict[str, list[tuple[Any, ...]]]] = {}
    for label, server in (("two workers", cluster), ("one worker", single)):
        ids = {name: new_feeder(server, name) for name in names}
        streams = [stream(fid, start) for fid in ids.values()]
        with ThreadPoolExecutor(len(names)) as pool:
            list(pool.map(post_all, [server] * len(names), streams))
        runs[label] = {name: journal(server, fid) for name, fid in ids.items()}
    assert all(len(entries) >= BATCHES for entries in runs["one worker"].values())
    assert runs["two workers"] == runs["one worker"]


def test_one_worker_leads_and_another_takes_over_when_it_dies(cluster: Served) -> None:
    leader = _leaders(cluster)[-1]
    assert len(set(_leaders(cluster))) == 1
    os.kill(leader, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while not set(_leaders(cluster)) - {leader}:
        assert time.monotonic() < deadline, cluster.log_path.read_text()[-3000:]
        time.sleep(0.1)
    successor = _leaders(cluster)[-1]
    assert successor != leader and [p for p in set(_leaders(cluster)) if _alive(p)] == \
        [successor]
    answers = post_all(cluster, stream(new_feeder(cluster, "after failover"), started_us())[:4])
    assert [a["stored"] for a in answers] == [READINGS_PER_BATCH] * 4


def test_cluster_jobs_run_in_one_candidate_and_move_when_it_stops(tmp_path: Path) -> None:
    """Two processes' background work on one database (two runtimes here): the cluster jobs,
    the feeder adapters among them, are built and run by one; when it stops, by the other."""
    with database("postgresql", tmp_path) as url:
        upgrade(url)
        settings = Settings(database_url=url, data_dir=tmp_path, dispatch_in_serve=False,
                            retention_interval_s=0)
        runtimes = [build_runtime(settings) for _ in range(2)]
        built: list[int] = []
        running: set[int] = set()

        def jobs(n: int) -> list[Callable[[threading.Event], object]]:
            built.append(n)

            def adapter(stop: threading.Event) -> None:
                running.add(n)
                stop.wait()
                running.discard(n)

            return [adapter]

        backgrounds = [Background(r) for r in runtimes]
        try:
            for n, background in enumerate(backgrounds):
                background.start(cluster=functools.partial(jobs, n))
            until(lambda: len(running) == 1)
            time.sleep(3 * CANDIDATE_RETRY_S)  # the other candidate tries, and fails, again
            first = built[0]
            assert built == [first] and running == {first}
            backgrounds[first].stop()
            until(lambda: running == {1 - first})
            assert built == [first, 1 - first]
        finally:
            for background, runtime in zip(backgrounds, runtimes, strict=True):
                background.stop()
                runtime.close()


def until(condition: Callable[[], bool], timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def _leaders(server: Served) -> list[int]:
    return [int(pid) for pid in LEADS.findall(server.log_path.read_text())]


def test_several_workers_are_refused_on_sqlite(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'one.db'}"
    code, _out, err = run_cli(["serve", "--workers", "2"], database_url=url,
                              data_dir=str(tmp_path))
    assert code == 2 and err.count("\n") == 1
    assert "--workers 2 needs PostgreSQL" in err
    code, _out, err = run_cli(["serve", "--workers", "0"], database_url=url)
    assert code == 2 and "a whole number, 1 or more" in err


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a killed worker stays a zombie until uvicorn reaps it)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status


def test_batches_naming_feeders_in_opposite_orders_never_deadlock(cluster: Served) -> None:
    """Each batch takes its feeders' rule-state locks in feeder-id order, whatever order its
    readings name them in; otherwise these two clients deadlock (PostgreSQL aborts one: 5xx)."""
    first, second = new_feeder(cluster, "crossed a"), new_feeder(cluster, "crossed b")
    size, rounds = 1_000, 12
    start = started_us()

    def chunk(feeder_id: int, n: int) -> list[dict[str, Any]]:
        return [{"feeder_id": feeder_id, "channel": "screw_torque_nm", "source": "http",
                 "time": iso(start + (n * size + i) * 1_000), "value": 300.0 + i % 7}
                for i in range(size)]

    forward = [[*chunk(first, 2 * n), *chunk(second, 2 * n)] for n in range(rounds)]
    backward = [[*chunk(second, 2 * n + 1), *chunk(first, 2 * n + 1)] for n in range(rounds)]
    with ThreadPoolExecutor(2) as pool:
        answers = [a for part in pool.map(post_all, [cluster] * 2, [forward, backward])
                   for a in part]
    assert sum(a["stored"] for a in answers) == 4 * rounds * size
    assert sql(cluster, "SELECT feeder_id, message FROM alarm_journal WHERE rule = "
               "'dq_alarms_not_evaluated'") == []  # a deadlock victim's feeder raises it
