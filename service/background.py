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
from service.runtime import Runtime, dispatch_config
from service.webhooks.dispatcher import Dispatcher

log = logging.getLogger("plugwatch.background")

TICK_S = 1.0
"""How often wall-clock alarm work runs [s]"""


@dataclass
class Background:
    """Threads started with :meth:`start` and joined by :meth:`stop`."""

    runtime: Runtime
    stop_event: threading.Event = field(default_factory=threading.Event)
    threads: list[threading.Thread] = field(default_factory=list)

    def start(self, extra: list[Callable[[threading.Event], object]] | None = None) -> None:
        targets: list[Callable[[threading.Event], object]] = [self._tick_forever]
        if self.runtime.settings.dispatch_in_serve:
            targets.append(self._dispatch_forever)
        if self.runtime.settings.retention_interval_s > 0:
            targets.append(self._history_forever)
        for target in targets + (extra or []):
            thread = threading.Thread(target=self._guard(target), daemon=True,
                                      name=getattr(target, "__name__", "worker"))
            thread.start()
            self.threads.append(thread)

    def stop(self, timeout_s: float = 20.0) -> None:
        self.stop_event.set()
        for thread in self.threads:
            thread.join(timeout_s)

    def _guard(self, target: Callable[[threading.Event], object]) -> Callable[[], None]:
        def run() -> None:
            try:
                target(self.stop_event)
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
                with self.runtime.sessions() as session, session.begin():
                    alarms.tick(session, now_us())
            except Exception:  # a failed round (database busy) is retried next tick
                log.exception("alarm tick failed")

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
