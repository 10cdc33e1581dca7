"""The event hub's bounds without a server, on both engines (its journal tail reads the
database): readings coalesced by the clock, the ring buffer and its reset, a slow client
dropped, replay after an id without gap or duplicate."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator

import pytest

from core.clock import now_us
from service import events
from service.events import EventHub
from service.ingest import Reading
from service.runtime import build_runtime
from service.settings import Settings


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def hub(settings: Settings) -> Iterator[tuple[EventHub, Clock, asyncio.AbstractEventLoop]]:
    runtime = build_runtime(settings)
    clock = Clock()
    hub = EventHub(runtime.sessions, clock)
    loop = asyncio.new_event_loop()
    yield hub, clock, loop
    hub.stop()
    loop.close()
    runtime.close()


def batch(feeder_id: int, value: float, ts_us: int | None = None) -> list[Reading]:
    return [Reading(feeder_id, 1, ts_us or now_us(), value, 1)]


def test_readings_are_coalesced_per_feeder(
        hub: tuple[EventHub, Clock, asyncio.AbstractEventLoop]) -> None:
    h, clock, loop = hub
    client = h.subscribe(loop, None, None)
    for i in range(10):
        h.readings(batch(1, 100.0 + i))
        h.readings(batch(2, 200.0 + i))
    assert [e.feeder_id for e in client.queue] == [1, 2]  # one each, at once
    assert '"screw_torque_nm":100.0' in client.queue[0].data
    clock.t += 1 / events.MAX_READING_RATE_HZ
    h._flush_due()
    later = list(client.queue)[2:]
    assert len(later) == 2 and '"screw_torque_nm":109.0' in later[0].data  # the newest kept
    h.readings(batch(1, 50.0, ts_us=1))  # older than what was sent: not the latest
    clock.t += 1
    h._flush_due()
    assert len(client.queue) == 5 and '"screw_torque_nm":50.0' in client.queue[-1].data


def test_the_buffer_is_bounded_and_an_old_id_resets(
        hub: tuple[EventHub, Clock, asyncio.AbstractEventLoop],
        monkeypatch: pytest.MonkeyPatch) -> None:
    h, clock, loop = hub
    first = h.subscribe(loop, None, None)  # starts the hub
    monkeypatch.setattr(events, "CLIENT_QUEUE_EVENTS", 10**6)
    total = events.BUFFER_EVENTS + 5
    for i in range(total):
        clock.t += 1
        h.readings(batch(1, float(i)))
    ids = [e.id for e in first.queue]
    assert len(ids) == total and ids == list(range(ids[0], ids[0] + total))
    assert len(h.buffer) == events.BUFFER_EVENTS
    replayed = h.subscribe(loop, None, str(ids[-3]))
    assert [e.id for e in replayed.queue] == ids[-2:]
    edge = h.subscribe(loop, None, str(ids[4]))  # the oldest kept is ids[5]
    assert [e.id for e in edge.queue] == ids[5:]
    gone = h.subscribe(loop, None, str(ids[3]))
    assert [e.kind for e in gone.queue] == ["reset"]
    future = h.subscribe(loop, None, str(ids[-1] + 1))
    assert [e.kind for e in future.queue] == ["reset"]


def test_a_slow_client_is_dropped(hub: tuple[EventHub, Clock, asyncio.AbstractEventLoop],
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    h, clock, loop = hub
    monkeypatch.setattr(events, "CLIENT_QUEUE_EVENTS", 5)
    slow, other = h.subscribe(loop, None, None), h.subscribe(loop, [2], None)
    for i in range(6):
        clock.t += 1
        h.readings(batch(1, float(i)))
    assert slow.dropped and not slow.queue
    assert not other.dropped and not other.queue  # feeder 1 is not its business
