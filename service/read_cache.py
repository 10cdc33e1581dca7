"""What a process keeps of rows that may change under it: verified API keys and sessions (the
key gate) and the database half of a feeder's prediction and status (their routes).

An entry holds until the first of:

- a commit in this process that wrote: a transaction of any engine of the process that ran a
  statement other than a ``SELECT`` bumps one process-wide :data:`GENERATION` when it commits
  (the ``commit`` event, just before) and again when its connection goes back to the pool
  (just after); the ingest pipeline bumps it after each batch commits (its ``COPY`` is not a
  statement SQLAlchemy sees). An entry is only good for the generation it was read under. So
  a key revoked, a session signed out, a reading stored or a feedstock assigned by this
  process (the API, the CLI, an adapter) is seen by the very next request. A reader notes the
  generation *before* it queries: a commit landing while it reads makes its entry stale.
  Transactions that only read (the webhook dispatcher's idle poll) leave the cache alone;
- ``ttl_s`` (``PLUGWATCH_CACHE_TTL_S``, 1 s) after it was read: the bound on a change made by
  another process sharing the database (another worker, a CLI in another shell, a replay);
- the wall-clock time its rows stop holding (``until_us``): a key's or a session's expiry, the
  time of a reading stored ahead of now, the start of a future feedstock assignment.

Nothing is cached when ``ttl_s`` is 0.
"""

from __future__ import annotations

import time
from collections.abc import Hashable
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
    """A counter bumped by every commit of this process."""

    value = 0

    @classmethod
    def bump(cls, *_args: Any) -> None:
        cls.value += 1


GENERATION = Generation
WROTE = "plugwatch_wrote"
"""The connection's ``info`` flag: its transaction ran a statement that may write"""
READS = ("SELECT", "BEGIN ", "PRAGMA", "SAVEPO", "RELEAS")
"""How statements that write nothing start"""


def _note_write(conn: Connection, _cursor: Any, statement: str, *_args: Any) -> None:
    if statement.lstrip()[:6].upper() not in READS:
        conn.info[WROTE] = True


def _on_commit(conn: Connection) -> None:
    if conn.info.get(WROTE):
        GENERATION.bump()


def _on_rollback(conn: Connection) -> None:
    conn.info.pop(WROTE, None)


def _on_checkin(_dbapi_connection: Any, record: Any) -> None:
    if record is not None and record.info.pop(WROTE, False):
        GENERATION.bump()


event.listen(Engine, "after_cursor_execute", _note_write)
event.listen(Engine, "commit", _on_commit)
event.listen(Engine, "rollback", _on_rollback)
event.listen(Pool, "checkin", _on_checkin)


@dataclass(frozen=True, slots=True)
class _Entry(Generic[V]):
    value: V
    generation: int
    stale_at_s: float
    """:data:`clock_s` past which another process may have changed it [s]"""
    until_us: int
    """Wall-clock time past which its rows no longer hold [µs]"""


class ReadCache(Generic[K, V]):
    """Values read from the database, each good for its generation, ``ttl_s`` and
    ``until_us``."""

    def __init__(self, ttl_s: float) -> None:
        self.ttl_s = ttl_s
        self._entries: dict[K, _Entry[V]] = {}

    def get(self, key: K) -> V | None:
        entry = self._entries.get(key)
        if (entry is None or entry.generation != GENERATION.value
                or clock_s() >= entry.stale_at_s or now_us() >= entry.until_us):
            return None
        return entry.value

    @staticmethod
    def mark() -> int:
        """The generation to pass to :meth:`put`: take it before reading the database."""
        return GENERATION.value

    def put(self, key: K, value: V, generation: int, until_us: int = FOREVER_US) -> None:
        """Keep ``value``, read under ``generation``, unless a commit came since."""
        if self.ttl_s <= 0 or generation != GENERATION.value:
            return
        if len(self._entries) >= MAX_ENTRIES:
            self._entries.clear()
        self._entries[key] = _Entry(value, generation, clock_s() + self.ttl_s, until_us)

    def clear(self) -> None:
        self._entries.clear()
