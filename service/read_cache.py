"""What a process keeps of rows that may change under it: verified API keys and sessions (the
key gate) and the database half of a feeder's prediction and status (their routes).

An entry holds until the first of:

- a commit in this process that wrote: a transaction of any engine of the process that ran a
  statement other than a ``SELECT`` bumps one process-wide :data:`GENERATION` when it commits
  (the ``commit`` event, just before) and again when its connection goes back to the pool
  (just after). An ingest batch (:func:`batch_for`, around the metered pipeline) bumps only
  its feeders' counters instead, before and after it commits (its ``COPY`` is not a statement
  SQLAlchemy sees): a control room's reads of other feeders stay cached while adapters stream.
  An entry is only good for the generation it was read under. So
  a key revoked, a session signed out, a reading stored or a feedstock assigned by this
  process (the API, the CLI, an adapter) is seen by the very next request. A reader notes the
  generation *before* it queries: a commit landing while it reads makes its entry stale.
  Transactions that only read (the webhook dispatcher's idle poll, an alarm tick that found
  nothing to change) leave the cache alone;
- ``ttl_s`` (``PLUGWATCH_CACHE_TTL_S``, 1 s) after it was read: the bound on a change made by
  another process sharing the database (another worker, a CLI in another shell, a replay);
- the wall-clock time its rows stop holding (``until_us``): a key's or a session's expiry, the
  time of a reading stored ahead of now, the start of a future feedstock assignment.

Nothing is cached when ``ttl_s`` is 0.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Hashable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from sqlalchemy import Connection, Engine, Pool, event

from core.clock import now_us

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

FOREVER_US = 2**63 - 1
MAX_ENTRIES = 4_096
"""Entries per cache; past that it starts again empty (keys and feeders are few)"""
clock_s = time.monotonic
"""The clock ``ttl_s`` runs on [s]"""


class Generation:
    """A counter bumped by every commit of this process that wrote."""

    value = 0
    _lock = threading.Lock()  # two threads bumping at once must not lose one (or go back)

    @classmethod
    def bump(cls, *_args: Any) -> None:
        with cls._lock:
            cls.value += 1


GENERATION = Generation
FEEDER_GENERATIONS: dict[int, int] = {}
"""Per feeder, a counter bumped by every ingest batch for it (:func:`batch_for`)"""
_batch = threading.local()
"""``feeders``: the feeders of the ingest batch this thread commits, if it commits one"""


@contextmanager
def batch_for(feeder_ids: set[int] | None, *, unseen_writes: bool = True) -> Iterator[None]:
    """While this thread stores an ingest batch for ``feeder_ids``, its commit makes only
    those feeders' cached reads stale (a batch writes nothing else a cache holds: not a key,
    not another feeder's readings, rule state or calibration); ``unseen_writes`` (it may write
    through the driver, as an ingest's ``COPY`` does): once more when it is done, whatever
    SQLAlchemy saw. None: feeders not known, every commit counts as usual."""
    if feeder_ids is None:
        yield
        return
    _batch.feeders = feeder_ids
    try:
        yield
    finally:
        _batch.feeders = None
        if unseen_writes:
            _bump_feeders(feeder_ids)


def _bump_feeders(feeder_ids: set[int]) -> None:
    with Generation._lock:
        if len(FEEDER_GENERATIONS) >= MAX_ENTRIES:  # counters start again: every entry goes
            FEEDER_GENERATIONS.clear()
            Generation.value += 1
        for feeder_id in feeder_ids:
            FEEDER_GENERATIONS[feeder_id] = FEEDER_GENERATIONS.get(feeder_id, 0) + 1


def _bump_for_commit() -> None:
    feeders = getattr(_batch, "feeders", None)
    if feeders is None:
        GENERATION.bump()
    else:
        _bump_feeders(feeders)
WROTE = "plugwatch_wrote"
"""The connection's ``info`` flag: its transaction ran a statement that may write"""
READS = ("SELECT", "BEGIN ", "PRAGMA", "SAVEPO", "RELEAS")
"""How statements that write nothing start"""
LOCK_ONLY = "plugwatch_lock_only"
"""Execution option of a statement that changes no value, only takes a lock (the tick's
no-op ``UPDATE`` of a rule state on SQLite): not a write to the cache"""


def _note_write(conn: Connection, _cursor: Any, statement: str, _parameters: Any,
                context: Any, _executemany: bool) -> None:
    if statement.lstrip()[:6].upper() not in READS and not (
            context is not None and context.execution_options.get(LOCK_ONLY)):
        conn.info[WROTE] = True


def _on_commit(conn: Connection) -> None:
    if conn.info.get(WROTE):
        _bump_for_commit()


def _on_rollback(conn: Connection) -> None:
    conn.info.pop(WROTE, None)


def _on_checkin(_dbapi_connection: Any, record: Any) -> None:
    if record is not None and record.info.pop(WROTE, False):
        _bump_for_commit()


event.listen(Engine, "after_cursor_execute", _note_write)
event.listen(Engine, "commit", _on_commit)
event.listen(Engine, "rollback", _on_rollback)
event.listen(Pool, "checkin", _on_checkin)


@dataclass(frozen=True, slots=True)
class _Entry(Generic[V]):
    value: V
    generation: tuple[int, int]
    stale_at_s: float
    """:data:`clock_s` past which another process may have changed it [s]"""
    until_us: int
    """Wall-clock time past which its rows no longer hold [µs]"""


class ReadCache(Generic[K, V]):
    """Values read from the database, each good for its generation, ``ttl_s`` and
    ``until_us``; ``by_feeder``: the keys are feeder ids, and an ingest batch for a feeder
    makes only its entry stale."""

    def __init__(self, ttl_s: float, by_feeder: bool = False) -> None:
        self.ttl_s, self.by_feeder = ttl_s, by_feeder
        self._entries: dict[K, _Entry[V]] = {}

    def get(self, key: K) -> V | None:
        entry = self._entries.get(key)
        if (entry is None or entry.generation != self.mark(key)
                or clock_s() >= entry.stale_at_s or now_us() >= entry.until_us):
            return None
        return entry.value

    def mark(self, key: K) -> tuple[int, int]:
        """The generation to pass to :meth:`put`: take it before reading the database."""
        batches = FEEDER_GENERATIONS.get(key, 0) if self.by_feeder else 0  # type: ignore[call-overload]
        return GENERATION.value, batches

    def put(self, key: K, value: V, generation: tuple[int, int],
            until_us: int = FOREVER_US) -> None:
        """Keep ``value``, read under ``generation``, unless a commit came since."""
        if self.ttl_s <= 0 or generation != self.mark(key):
            return
        if len(self._entries) >= MAX_ENTRIES:
            self._entries.clear()
        self._entries[key] = _Entry(value, generation, clock_s() + self.ttl_s, until_us)

    def clear(self) -> None:
        self._entries.clear()
