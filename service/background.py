"""Work ``plugwatch serve`` does beside answering requests: deliver webhooks, judge staleness and
expired shelves by the wall clock, keep history (partitions ahead, retention), and run the
adapters it was asked to run."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from core.clock import now_us
from service.alarms.engine import AlarmEngine
from service.history.retention import maintain
from service.leadership import Leadership
from service.read_cache import batch_for
from service.runtime import Runtime, dispatch_config
from service.webhooks.dispatcher import Dispatcher

log = logging.getLogger("plugwatch.background")

TICK_S = 1.0
"""How often wall-clock alarm work runs [s]"""


Worker = Callable[[threading.Event], object]
"""A background job: runs until the event it is given is set"""


@dataclass
class Background:
    """Threads started with :meth:`start` and joined by :meth:`stop`.

    On SQLite (one process serves) every job runs here. On PostgreSQL the jobs that must run
    once per cluster (the tick, the dispatcher, history upkeep and ``cluster`` jobs such as the
    feeder adapters) run only while this process holds the leadership lock
    (service/leadership.py); ``per_process`` jobs run in every process regardless."""

    runtime: Runtime
    stop_event: threading.Event = field(default_factory=threading.Event)
    threads: list[threading.Thread] = field(default_factory=list)
    leadership: Leadership | None = None
    """This process's candidacy (PostgreSQL only), once started"""

    def start(self, extra: list[Worker] | None = None, *,
              cluster: Callable[[], list[Worker]] | None = None,
              per_process: list[Worker] | None = None) -> None:
        """Start the jobs: ``extra`` and what ``cluster()`` builds (when this process leads)
        run once per cluster, ``per_process`` in every process."""
        def singletons() -> list[Worker]:
            return self._own_jobs() + (extra or []) + (cluster() if cluster else [])

        if self.runtime.engine.dialect.name == "postgresql":
            self.leadership = Leadership(self.runtime.engine, self._lead(singletons))
            jobs: list[Worker] = [self.leadership.run]
        else:
            jobs = singletons()
        self.threads += _spawn(self._guard, jobs + (per_process or []), self.stop_event)

    def stop(self, timeout_s: float = 20.0) -> None:
        self.stop_event.set()
        for thread in self.threads:
            thread.join(timeout_s)

    def _own_jobs(self) -> list[Worker]:
        jobs: list[Worker] = [self._tick_forever]
        if self.runtime.settings.dispatch_in_serve:
            jobs.append(self._dispatch_forever)
        if self.runtime.settings.retention_interval_s > 0:
            jobs.append(self._history_forever)
        return jobs

    def _lead(self, singletons: Callable[[], list[Worker]]) -> Worker:
        def lead_cluster(term: threading.Event) -> None:
            threads = _spawn(self._guard, singletons(), term)
            term.wait()
            for thread in threads:
                thread.join(20.0)
            self.runtime.adapters.clear()  # their counters belong to the next leader now

        return lead_cluster

    def _guard(self, target: Worker) -> Callable[[threading.Event], None]:
        def run(stop: threading.Event) -> None:
            try:
                target(stop)
            except Exception:  # a crashed worker is logged; the service keeps answering
                log.exception("background worker %s stopped", getattr(target, "__name__", ""))

        return run

    def _dispatch_forever(self, stop: threading.Event) -> None:
        with Dispatcher(self.runtime.engine,
                        dispatch_config(self.runtime.settings)) as dispatcher:
            dispatcher.run_forever(stop)

    def _tick_forever(self, stop: threading.Event) -> None:
        alarms = AlarmEngine()
        while not stop.wait(TICK_S):
            try:
                self.tick_round(alarms)
            except Exception:  # a failed round (database busy) is retried next tick
                log.exception("alarm tick failed")

    def tick_round(self, alarms: AlarmEngine) -> None:
        """One round of wall-clock alarm work: a transaction per feeder, so a feeder's
        rule-state lock is held for its own work only, not while the tick walks the others;
        each commit that changed something makes only its feeder's cached reads stale, not
        every key's and feeder's once a second (the lock alone changes nothing)."""
        with self.runtime.sessions() as session:
            feeder_ids = alarms.ticked(session)
        for feeder_id in feeder_ids:
            with batch_for({feeder_id}, unseen_writes=False), self.runtime.sessions() as \
                    session, session.begin():
                alarms.tick(session, now_us(), [feeder_id])

    def _history_forever(self, stop: threading.Event) -> None:
        """Partitions ahead of need and retention, at start and every interval."""
        settings = self.runtime.settings
        while not stop.is_set():
            try:
                for report in maintain(self.runtime.engine, settings.retention_days, now_us(),
                                       stop=stop):
                    if report.rows:
                        log.info("retention %s: %d rows deleted (%d steps, longest %.1f ms)",
                                 report.level, report.rows, report.steps,
                                 report.longest_step_ms)
            except Exception:  # a failed round (database busy, lock timeout) is retried
                log.exception("history maintenance failed")
            stop.wait(settings.retention_interval_s)


def _spawn(guard: Callable[[Worker], Callable[[threading.Event], None]], jobs: list[Worker],
           stop: threading.Event) -> list[threading.Thread]:
    threads = [threading.Thread(target=guard(job), args=(stop,), daemon=True,
                                name=getattr(job, "__name__", "worker")) for job in jobs]
    for thread in threads:
        thread.start()
    return threads
