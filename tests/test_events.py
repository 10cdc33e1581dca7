"""GET /v1/events over a real ``plugwatch serve`` process on each engine, read with httpx
streaming: readings and alarm journal rows arrive as events after they commit, bursts are
coalesced to at most 4 events per second per feeder, a reconnect with Last-Event-ID continues
without gap or duplicate (or is told to reset), the feeder filter holds, a key is needed."""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from itertools import pairwise
from pathlib import Path
from typing import Any

import httpx
import pytest

from conftest import DEMO_GEOMETRY_JSON, DRIVE_JSON
from served import Served, database, served

WAIT_S = 20.0
"""Longest wait for an expected event before the test fails (never a timing assertion)"""
TORQUE = "screw_torque_nm"


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def service(request: pytest.FixtureRequest,
            tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    folder = tmp_path_factory.mktemp(f"events-{request.param}")
    with database(request.param, folder) as url, served(url, folder) as running:
        yield running


@dataclass
class Event:
    id: int
    kind: str
    data: dict[str, Any]


class Listener:
    """One event stream read on its own thread; it stops after ``stop_after`` events (then
    disconnects) or when the server ends the stream (``duration_s``)."""

    def __init__(self, service: Served, headers: dict[str, str] | None = None,
                 params: dict[str, Any] | None = None, last_event_id: int | str | None = None,
                 stop_after: int | None = None, duration_s: float = 60.0) -> None:
        self.events: queue.Queue[Event] = queue.Queue()
        self.opened = threading.Event()
        self.status: int | None = None
        self.pings = 0
        sent = {**(service.admin if headers is None else headers)}
        if last_event_id is not None:
            sent["Last-Event-ID"] = str(last_event_id)
        self.thread = threading.Thread(target=self._read, daemon=True, args=(
            f"{service.base}/v1/events", sent, {**(params or {}), "duration_s": duration_s},
            stop_after))
        self.thread.start()
        assert self.opened.wait(WAIT_S), "the stream did not open"

    def _read(self, url: str, headers: dict[str, str], params: dict[str, Any],
              stop_after: int | None) -> None:
        fields: dict[str, str] = {}
        count = 0
        try:
            with httpx.stream("GET", url, headers=headers, params=params, timeout=WAIT_S) as r:
                self.status = r.status_code
                if r.status_code != 200:
                    self.body = r.read().decode()
                    return
                for line in r.iter_lines():
                    if line.startswith("retry:"):
                        self.opened.set()  # subscribed: the hub queues from here on
                    elif line.startswith(":"):
                        self.pings += 1
                    elif line:
                        name, _, value = line.partition(": ")
                        fields[name] = value
                    elif "event" in fields:
                        self.events.put(Event(int(fields["id"]), fields["event"],
                                              json.loads(fields["data"])))
                        fields, count = {}, count + 1
                        if stop_after is not None and count >= stop_after:
                            return
        finally:
            self.opened.set()

    def next(self) -> Event:
        try:
            return self.events.get(timeout=WAIT_S)
        except queue.Empty:
            raise AssertionError(f"no event within {WAIT_S} s") from None

    def until(self, done: Any) -> list[Event]:
        """Events up to and including the first for which ``done(event)`` holds."""
        got = [self.next()]
        while not done(got[-1]):
            got.append(self.next())
        return got


def post_torque(service: Served, values: list[float], feeder_id: int = 1) -> None:
    start = datetime.now(UTC) - timedelta(seconds=len(values))
    r = httpx.post(f"{service.base}/v1/readings", headers=service.admin, timeout=30, json={
        "readings": [{"feeder_id": feeder_id, "time": (start + timedelta(
            milliseconds=i)).isoformat(), "channel": TORQUE, "value": v}
            for i, v in enumerate(values)]})
    assert r.status_code == 200, r.text


def is_value(value: float) -> Any:
    return lambda e: e.kind == "reading" and e.data["channels"].get(TORQUE) == value


def test_a_committed_reading_arrives_as_an_event(service: Served) -> None:
    listener = Listener(service)
    post_torque(service, [311.0, 312.5])
    [event] = listener.until(is_value(312.5))
    assert event.data["feeder_id"] == 1 and event.kind == "reading"
    assert event.data["time"].endswith("Z")


def test_an_alarm_action_arrives_as_a_journal_entry(service: Served) -> None:
    listener = Listener(service)
    r = httpx.post(f"{service.base}/v1/alarms/1/seizure_torque_high/comments",
                   headers=service.admin, json={"text": "checked the chute"})
    assert r.status_code in (200, 201), r.text
    got = listener.until(lambda e: e.kind == "alarm" and e.data["event"] == "comment")
    assert got[-1].data["message"] == "checked the chute" and got[-1].data["feeder_id"] == 1
    assert got[-1].data["id"] == r.json()["id"]


def test_bursts_are_coalesced_to_four_events_a_second(service: Served) -> None:
    listener = Listener(service)
    posts = 60
    started = time.monotonic()
    for i in range(posts):
        post_torque(service, [400.0 + i])
    got = [e for e in listener.until(is_value(400.0 + posts - 1))
           if e.kind == "reading" and e.data["feeder_id"] == 1]
    span_s = time.monotonic() - started
    assert len(got) <= 4 * span_s + 1, (len(got), span_s)
    assert len(got) < posts  # coalesced, and the newest value is never lost
    assert [e.id for e in got] == sorted({e.id for e in got})


def test_a_reconnect_with_last_event_id_has_no_gap_and_no_duplicate(service: Served) -> None:
    reference = Listener(service)
    first = Listener(service, stop_after=3)
    for i in range(8):
        post_torque(service, [500.0 + i])
        time.sleep(0.3)  # each its own event
    seen = [first.next() for _ in range(3)]
    first.thread.join(WAIT_S)
    for i in range(8, 12):
        post_torque(service, [500.0 + i])
        time.sleep(0.3)
    expected = reference.until(is_value(511.0))
    again = Listener(service, last_event_id=seen[-1].id)
    rest = again.until(lambda e: e.id == expected[-1].id)
    assert [e.id for e in seen + rest] == [e.id for e in expected]
    assert [e.data for e in seen + rest] == [e.data for e in expected]
    assert all(b.id == a.id + 1 for a, b in pairwise(expected))


def test_an_id_older_than_the_buffer_gets_a_reset(service: Served) -> None:
    for stale in (1, "not-a-number"):
        listener = Listener(service, last_event_id=stale)
        assert listener.next().kind == "reset"


def test_the_feeder_filter_holds(service: Served) -> None:
    made = httpx.post(f"{service.base}/v1/feeders", headers=service.admin, json={
        "name": "feeder filter", "geometry": DEMO_GEOMETRY_JSON, "drive": DRIVE_JSON})
    assert made.status_code == 201, made.text
    other = made.json()["id"]
    listener = Listener(service, params={"feeder_id": other})
    post_torque(service, [601.0], feeder_id=1)
    post_torque(service, [602.0], feeder_id=other)
    event = listener.next()
    assert event.kind == "reading" and event.data["feeder_id"] == other


def test_the_stream_needs_a_reading_key(service: Served) -> None:
    assert Listener(service, headers={}).status == 401
    made = httpx.post(f"{service.base}/v1/keys", headers=service.admin,
                      json={"name": "adapter", "scopes": ["ingest"]})
    ingest = {"Authorization": f"Bearer {made.json()['key']}"}
    assert Listener(service, headers=ingest).status == 403
    unknown = Listener(service, params={"feeder_id": 2**31 - 1})
    assert unknown.status == 422 and "query.feeder_id" in unknown.body
    signed_in = httpx.post(f"{service.base}/v1/session",
                           json={"api_key": service.admin_key})
    cookie = {"Cookie": f"plugwatch_session={signed_in.cookies['plugwatch_session']}"}
    listener = Listener(service, headers=cookie)
    post_torque(service, [701.0])
    assert listener.until(is_value(701.0))[-1].data["feeder_id"] == 1



def test_revoking_the_key_ends_an_open_stream(tmp_path: Path) -> None:
    """At the next ping (here every second) the stream learns that its key was revoked."""
    with database("sqlite", tmp_path) as url, served(url, tmp_path,
                                                     events_ping_s="1") as service:
        made = httpx.post(f"{service.base}/v1/keys", headers=service.admin,
                          json={"name": "screen", "scopes": ["read"]}).json()
        listener = Listener(service, headers={"Authorization": f"Bearer {made['key']}"})
        httpx.post(f"{service.base}/v1/keys/{made['id']}/revoke", headers=service.admin)
        listener.thread.join(WAIT_S)
        assert not listener.thread.is_alive(), "the stream outlived its key"
        assert listener.pings <= 2
