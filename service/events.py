"""The live event hub behind ``GET /v1/events`` (server-sent events), one per process.

What it publishes, each event with a strictly increasing integer id:

- ``reading``: the latest committed value of each channel of a feeder, coalesced to at most
  :data:`MAX_READING_RATE_HZ` events per second per feeder however fast readings arrive. The
  ingest pipeline hands the hub every batch *after* its transaction commits
  (``IngestPipeline.after_commit``), so nothing rolled back is ever shown;
- ``alarm``: every alarm journal row (a transition or an operator action), read from the
  append-only journal once committed, whoever wrote it: ingest, the wall-clock tick, the
  action endpoints, the OPC UA / Modbus actions, and other processes sharing the database.
  Every commit of this process (a batch; any ORM session, by the runtime's ``after_commit``
  listener) pokes the tail (:meth:`EventHub.poke`); it also polls every
  :data:`JOURNAL_POLL_S`. On PostgreSQL ids can commit out of order, so ids skipped over are
  looked for again for :data:`GAP_WAIT_S` before they are given up.

Every event enters a bounded ring buffer (:data:`BUFFER_EVENTS`) from which a client
reconnecting with ``Last-Event-ID`` is replayed exactly the events after its id (no gap, no
duplicate); an id older than the buffer, or not from this process, gets a ``reset`` instead.
Each client has a bounded queue (:data:`CLIENT_QUEUE_EVENTS`); a client that falls that far
behind is dropped and reconnects. Ids start at the hub's start time in µs, so a restarted
process never reuses an id a client still holds.

The hub is per process: with several workers, a client sees the readings committed by the
worker it is connected to; alarm events come from the shared journal, so every worker shows
every alarm (docs/architecture.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session, sessionmaker

from core.channels import BY_CODE
from core.clock import iso_z, now_us
from service.alarms.queries import journal_public
from service.ingest import Reading
from service.tables import JournalRow

log = logging.getLogger("plugwatch.events")

MAX_READING_RATE_HZ = 4.0
"""Most reading events per second per feeder"""
BUFFER_EVENTS = 10_000
"""Events kept for Last-Event-ID replay"""
CLIENT_QUEUE_EVENTS = 2_000
"""Events a client may fall behind before it is dropped"""
PING_S = 15.0
"""A ``: ping`` comment this often keeps proxies and the browser from timing out [s]
(PLUGWATCH_EVENTS_PING_S)"""
JOURNAL_POLL_S = 0.25
"""How often the journal is read for rows no poke announced (other processes) [s]"""
GAP_WAIT_S = 30.0
"""How long a journal id skipped over is looked for (a transaction still open) [s]"""
MAX_GAPS = 1_000
RETRY_MS = 2_000
"""The reconnection delay the stream asks the browser for [ms]"""


@dataclass(frozen=True, slots=True)
class Event:
    id: int
    kind: str
    """reading, alarm or reset"""
    feeder_id: int | None
    data: str
    """The JSON payload"""

    def encode(self) -> bytes:
        return f"id: {self.id}\nevent: {self.kind}\ndata: {self.data}\n\n".encode()


@dataclass(eq=False)
class Subscriber:
    """One connected client: its filter and its bounded queue, woken on its event loop."""

    loop: asyncio.AbstractEventLoop
    feeders: frozenset[int] | None
    queue: deque[Event] = field(default_factory=deque)
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    dropped: bool = False

    def wants(self, event: Event) -> bool:
        return self.feeders is None or event.feeder_id is None or event.feeder_id in self.feeders

    def offer(self, event: Event) -> None:
        """Queue ``event`` (from any thread, under the hub's lock)."""
        if self.dropped or not self.wants(event):
            return
        if len(self.queue) >= CLIENT_QUEUE_EVENTS:
            self.dropped = True  # too slow: it reconnects and is replayed from the buffer
            self.queue.clear()
        else:
            self.queue.append(event)
        try:
            self.loop.call_soon_threadsafe(self.wake.set)
        except RuntimeError:  # its loop has closed: the client is gone
            self.dropped = True


@dataclass
class _Pending:
    """A feeder's channels updated since its last reading event."""

    channels: dict[str, tuple[int, float]] = field(default_factory=dict)
    last_emit_s: float = float("-inf")


class EventHub:
    """The process's event hub (see the module docstring). Idle until the first client
    subscribes: before that nobody holds an id to be replayed from."""

    def __init__(self, sessions: sessionmaker[Session],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.sessions, self.clock = sessions, clock
        self.lock = threading.Lock()
        self.buffer: deque[Event] = deque(maxlen=BUFFER_EVENTS)
        self.next_id = now_us()
        self.subscribers: set[Subscriber] = set()
        self.pending: dict[int, _Pending] = {}
        self.active = False
        self._journal_after = 0
        self._gaps: dict[int, float] = {}
        self._poked = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ---------------------------------------------------------------- publishing

    def readings(self, batch: Sequence[Reading]) -> None:
        """A committed batch (the pipeline's after-commit listener): the newest value of each
        feeder's channels, sent now or as soon as the feeder's rate allows."""
        if not self.active or not batch:
            return
        now = self.clock()
        with self.lock:
            for r in batch:
                pending = self.pending.setdefault(r.feeder_id, _Pending())
                name = BY_CODE[r.channel].name
                held = pending.channels.get(name)
                if held is None or r.ts_us >= held[0]:
                    pending.channels[name] = (r.ts_us, r.value)
            self._emit_due(now)
        self._poked.set()  # the batch may have raised alarms; and a due flush may be nearer

    def poke(self) -> None:
        """Something committed journal rows in this process: read the journal now."""
        self._poked.set()

    def _emit_reading(self, feeder_id: int, pending: _Pending, now: float) -> None:
        newest = max(ts for ts, _ in pending.channels.values())
        data = {"feeder_id": feeder_id, "time": iso_z(newest),
                "channels": {name: value for name, (_, value) in pending.channels.items()}}
        pending.channels, pending.last_emit_s = {}, now
        self._append("reading", feeder_id, data)

    def _append(self, kind: str, feeder_id: int | None, data: dict[str, Any]) -> None:
        """Number, buffer and fan out one event (the lock is held)."""
        event = Event(self.next_id, kind, feeder_id, json.dumps(data, separators=(",", ":")))
        self.next_id += 1
        self.buffer.append(event)
        for subscriber in self.subscribers:
            subscriber.offer(event)

    # ---------------------------------------------------------------- subscribing

    def subscribe(self, loop: asyncio.AbstractEventLoop, feeders: Iterable[int] | None,
                  last_event_id: str | None) -> Subscriber:
        """A new client, queued first with what it missed since ``last_event_id`` (or a
        ``reset`` if that is no longer known), then every new event: under one lock, so
        nothing falls between the replay and the live events."""
        self._start()
        subscriber = Subscriber(loop, frozenset(feeders) if feeders else None)
        with self.lock:
            for event in self._replay(last_event_id):
                subscriber.offer(event)
            self.subscribers.add(subscriber)
        return subscriber

    def end_streams(self) -> None:
        """The server is shutting down: every stream ends now (its client reconnects to the
        next process and is told to reset)."""
        with self.lock:
            for subscriber in self.subscribers:
                subscriber.dropped = True
                with contextlib.suppress(RuntimeError):  # its loop has closed already
                    subscriber.loop.call_soon_threadsafe(subscriber.wake.set)

    def unsubscribe(self, subscriber: Subscriber) -> None:
        with self.lock:
            self.subscribers.discard(subscriber)

    def _replay(self, last_event_id: str | None) -> list[Event]:
        if last_event_id is None:
            return []
        oldest = self.buffer[0].id if self.buffer else self.next_id
        try:
            after = int(last_event_id.strip())
        except ValueError:
            after = -1
        if not oldest - 1 <= after < self.next_id:  # fell out of the buffer, or not ours
            return [Event(self.next_id - 1, "reset", None, json.dumps(
                {"reason": "the events after this id are no longer buffered: refetch"}))]
        return [e for e in self.buffer if e.id > after]

    # ---------------------------------------------------------------- the worker

    def _start(self) -> None:
        with self.lock:
            if self._thread is not None:
                return
            self._journal_after = self._newest_journal_id()
            self.active = True
            self._thread = threading.Thread(target=self._run, daemon=True, name="event-hub")
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._poked.set()
        if self._thread is not None:
            self._thread.join(10)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._poked.wait(self._sleep_s())
            self._poked.clear()
            try:
                self._flush_due()
                self._tail_journal()
            except Exception:  # database busy or gone for a moment: retried next round
                log.exception("event hub round failed")

    def _sleep_s(self) -> float:
        with self.lock:
            due = [p.last_emit_s + 1 / MAX_READING_RATE_HZ for p in self.pending.values()
                   if p.channels]
        wait = min(due, default=self.clock() + JOURNAL_POLL_S) - self.clock()
        return max(0.0, min(wait, JOURNAL_POLL_S))

    def _flush_due(self) -> None:
        with self.lock:
            self._emit_due(self.clock())

    def _emit_due(self, now: float) -> None:
        """Send each feeder's held values whose rate allows it now (the lock is held)."""
        for feeder_id, pending in self.pending.items():
            if pending.channels and now - pending.last_emit_s >= 1 / MAX_READING_RATE_HZ:
                self._emit_reading(feeder_id, pending, now)

    def _newest_journal_id(self) -> int:
        with self.sessions() as session:
            return int(session.scalar(select(func.max(JournalRow.id))) or 0)

    def _tail_journal(self) -> None:
        """Journal rows committed since the last round, in id order, and any skipped id that
        has committed since."""
        now = self.clock()
        with self.sessions() as session:
            newer = JournalRow.id > self._journal_after
            query = select(JournalRow).where(
                or_(newer, JournalRow.id.in_(list(self._gaps))) if self._gaps else newer)
            rows = list(session.scalars(query.order_by(JournalRow.id).limit(1000)))
            entries = [(row.id, row.feeder_id, journal_public(row).model_dump(mode="json"))
                       for row in rows]
        with self.lock:
            for row_id, feeder_id, entry in entries:
                self._gaps.pop(row_id, None)
                if row_id > self._journal_after:
                    for missing in range(self._journal_after + 1, row_id):
                        if len(self._gaps) < MAX_GAPS:
                            self._gaps[missing] = now + GAP_WAIT_S
                    self._journal_after = row_id
                self._append("alarm", feeder_id, entry)
            for missing, deadline in list(self._gaps.items()):
                if deadline <= now:
                    del self._gaps[missing]


def format_ping() -> bytes:
    return b": ping\n\n"


def format_retry() -> bytes:
    return f"retry: {RETRY_MS}\n\n".encode()



async def stream(hub: EventHub, subscriber: Subscriber,
                 still_valid: Callable[[], Awaitable[bool]], duration_s: float | None = None,
                 ping_s: float = PING_S) -> AsyncIterator[bytes]:
    """The text/event-stream of one client: the retry hint, then its events as they come, a
    ``: ping`` every ``ping_s`` (when the key that opened it is asked about again: a
    revoked or expired key, or a signed-out session, ends the stream). It ends when the
    client is dropped for falling behind, after ``duration_s`` if given, or when the client
    goes away (the server cancels it), and always unsubscribes."""
    loop = asyncio.get_running_loop()
    ends = loop.time() + duration_s if duration_s is not None else math.inf
    next_ping = loop.time() + ping_s
    try:
        yield format_retry()
        while True:
            subscriber.wake.clear()
            while subscriber.queue:
                yield subscriber.queue.popleft().encode()
            if subscriber.dropped:
                return
            now = loop.time()
            if now >= ends:
                return
            if now >= next_ping:
                if not await still_valid():
                    return
                yield format_ping()
                next_ping = now + ping_s
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(subscriber.wake.wait(),
                                       max(0.0, min(next_ping, ends) - now))
    finally:
        hub.unsubscribe(subscriber)
