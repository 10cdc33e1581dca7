"""Waking the dispatcher when an outbox row commits; its poll stays as the fallback.

PostgreSQL: the transaction that queues a message also runs ``NOTIFY plugwatch_outbox``, which
PostgreSQL delivers when (and only if) that transaction commits, to every session LISTENing, in
any process; each running dispatcher keeps one LISTEN connection of its own.

SQLite has no such signal across processes: a commit in this process that wrote outbox rows
sets the events of this process's dispatchers on the same database. The engine's ``commit``
event fires just before the commit completes, but the writer still holds SQLite's write lock
then, and a dispatcher's claim begins with ``BEGIN IMMEDIATE``, so the claim waits for the
commit and sees its rows. A dispatcher in another process on SQLite relies on its poll.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import defaultdict
from typing import Any

import psycopg
from sqlalchemy import Connection, Engine, event

log = logging.getLogger(__name__)

CHANNEL = "plugwatch_outbox"
"""The PostgreSQL notification channel a commit that queued messages notifies"""
STOP_CHECK_S = 0.25
"""How often a waiting dispatcher looks at its stop event [s]"""
RECONNECT_PAUSE_S = 2.0
"""Pause before a lost LISTEN connection is opened again [s]"""

_FLAG = "plugwatch_outbox_queued"
_lock = threading.Lock()
_waiting: dict[str, set[threading.Event]] = defaultdict(set)


def queued(conn: Connection) -> None:
    """Call in the transaction that wrote outbox rows: the dispatchers wake once it commits."""
    if conn.dialect.name == "postgresql":
        # PostgreSQL folds identical notifications of one transaction into one
        conn.exec_driver_sql(f"NOTIFY {CHANNEL}")
        return
    conn.info[_FLAG] = True
    engine = conn.engine
    if not event.contains(engine, "commit", _on_commit):
        event.listen(engine, "commit", _on_commit)
        event.listen(engine, "rollback", _on_rollback)


def _key(engine: Engine) -> str:
    return engine.url.render_as_string(hide_password=False)


def _on_commit(conn: Connection) -> None:
    if conn.info.pop(_FLAG, False):
        with _lock:
            for waiter in _waiting.get(_key(conn.engine), ()):
                waiter.set()


def _on_rollback(conn: Connection) -> None:
    conn.info.pop(_FLAG, None)


class Wakeup:
    """What a running dispatcher waits on between rounds: set by a commit that queued messages
    (and by the dispatcher itself when an attempt in flight ends)."""

    def __init__(self, engine: Engine, *, listen: bool = True) -> None:
        self.event = threading.Event()
        self.listening = threading.Event()
        """Set once notifications reach this dispatcher (at once on SQLite)"""
        self._key = _key(engine)
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._listen_on_commit = listen
        if not listen:
            self.listening.set()
        elif engine.dialect.name == "postgresql":
            conninfo = engine.url.set(drivername="postgresql").render_as_string(
                hide_password=False)
            self._thread = threading.Thread(target=self._listen, args=(conninfo,), daemon=True,
                                            name="outbox-listen")
            self._thread.start()
        else:
            with _lock:
                _waiting[self._key].add(self.event)
            self.listening.set()

    def wait(self, timeout_s: float, stop: threading.Event) -> bool:
        """Wait up to ``timeout_s`` for a wake-up (or ``stop``); whether one came."""
        if not self._listen_on_commit:
            stop.wait(timeout_s)
            return False
        deadline = time.monotonic() + timeout_s
        while not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            if self.event.wait(min(left, STOP_CHECK_S)):
                self.event.clear()
                return True
        return False

    def close(self) -> None:
        self._closed.set()
        with _lock:
            _waiting[self._key].discard(self.event)
        if self._thread is not None:
            self._thread.join(STOP_CHECK_S * 4 + 5)

    def _listen(self, conninfo: str) -> None:
        while not self._closed.is_set():
            try:
                with psycopg.connect(conninfo, autocommit=True, connect_timeout=5) as conn:
                    self._listen_on(conn)
            except psycopg.Error as error:
                self.listening.clear()
                log.warning("outbox LISTEN connection lost (%s); polling until it is back",
                            type(error).__name__)
                self._closed.wait(RECONNECT_PAUSE_S)

    def _listen_on(self, conn: psycopg.Connection[Any]) -> None:
        conn.execute(f"LISTEN {CHANNEL}")
        self.listening.set()
        log.info("listening for outbox notifications on %s", CHANNEL)
        self.event.set()  # whatever committed while nobody listened
        while not self._closed.is_set():
            for _notice in conn.notifies(timeout=STOP_CHECK_S):
                self.event.set()
