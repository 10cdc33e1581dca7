"""Once per cluster: the work only one process may do (feeder adapters, the integration servers,
the wall-clock tick, the dispatcher, history upkeep) runs in the process that holds a PostgreSQL
advisory lock.

Every ``plugwatch serve`` worker on PostgreSQL is a candidate: it tries ``pg_try_advisory_lock``
on a dedicated connection every :data:`CANDIDATE_RETRY_S`. The winner leads for as long as that
connection lives (a heartbeat query checks it); PostgreSQL releases a session's advisory locks
when its connection ends, so when the leader dies, or loses its connection, another candidate
takes the lock within one retry. A leader that finds its connection gone stops its work first.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from typing import Any

import psycopg
from sqlalchemy import Engine

log = logging.getLogger("plugwatch.leadership")

LOCK_KEY = 0x506C_7567_5761_7463
"""The advisory lock's bigint key ("PlugWatc"): one leader per database"""
CANDIDATE_RETRY_S = 1.0
"""How often a process that does not lead tries to take the lock [s]"""
HEARTBEAT_S = 1.0
"""How often the leader checks that its lock's connection still lives [s]"""

Lead = Callable[[threading.Event], object]
"""The leader's work: runs until the event it is given is set"""


def conninfo(engine: Engine) -> str:
    """A libpq URI for ``engine``'s PostgreSQL database (for a connection outside the pool)."""
    return engine.url.set(drivername="postgresql").render_as_string(hide_password=False)


class Leadership:
    """Stand for leadership of ``engine``'s database until stopped; lead with ``lead``."""

    def __init__(self, engine: Engine, lead: Lead) -> None:
        self._conninfo = conninfo(engine)
        self._lead = lead
        self.leading = threading.Event()
        """Set while this process leads"""

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                with psycopg.connect(self._conninfo, autocommit=True,
                                     connect_timeout=5) as conn:
                    if _try_lock(conn):
                        self._hold(conn, stop)
            except psycopg.Error as error:
                log.warning("leadership connection failed (%s: %s); standing again in %.0f s",
                            type(error).__name__, error, CANDIDATE_RETRY_S)
            stop.wait(CANDIDATE_RETRY_S)

    def _hold(self, conn: psycopg.Connection[Any], stop: threading.Event) -> None:
        term = threading.Event()
        worker = threading.Thread(target=self._lead, args=(term,), daemon=True,
                                  name="cluster-leader")
        log.info("process %d leads the cluster (advisory lock %d)", os.getpid(), LOCK_KEY)
        self.leading.set()
        worker.start()
        try:
            while not stop.wait(HEARTBEAT_S):
                conn.execute("SELECT 1")
        finally:
            term.set()
            worker.join()
            self.leading.clear()
            log.info("process %d no longer leads the cluster", os.getpid())


def _try_lock(conn: psycopg.Connection[Any]) -> bool:
    row = conn.execute("SELECT pg_try_advisory_lock(%s)", (LOCK_KEY,)).fetchone()
    return bool(row and row[0])
