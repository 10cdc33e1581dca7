"""Work ``plugwatch serve`` does beside answering requests: deliver webhooks, judge staleness and
expired shelves by the wall clock, and run the adapters it was asked to run."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import Engine
from sqlalchemy.orm import Session

from service.alarms.engine import AlarmEngine
from service.channels import now_us
from service.settings import Settings
from service.webhooks.dispatcher import DispatchConfig, Dispatcher

log = logging.getLogger("plugwatch.background")

TICK_S = 1.0
"""How often wall-clock alarm work runs [s]"""


def dispatch_config(settings: Settings) -> DispatchConfig:
    return DispatchConfig(timeout_s=settings.webhook_timeout_s,
                          schedule_s=settings.webhook_schedule,
                          jitter_fraction=settings.webhook_jitter_fraction)


@dataclass
class Background:
    """Threads started with :meth:`start` and joined by :meth:`stop`."""

    engine: Engine
    settings: Settings
    stop_event: threading.Event = field(default_factory=threading.Event)
    threads: list[threading.Thread] = field(default_factory=list)

    def start(self, extra: list[Callable[[threading.Event], object]] | None = None) -> None:
        targets: list[Callable[[threading.Event], object]] = [self._tick_forever]
        if self.settings.dispatch_in_serve:
            targets.append(self._dispatch_forever)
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
        with Dispatcher(self.engine, dispatch_config(self.settings)) as dispatcher:
            dispatcher.run_forever(stop)

    def _tick_forever(self, stop: threading.Event) -> None:
        alarms = AlarmEngine()
        while not stop.wait(TICK_S):
            try:
                with Session(self.engine) as session, session.begin():
                    alarms.tick(session, now_us())
            except Exception:  # a failed round (database busy) is retried next tick
                log.exception("alarm tick failed")


def feeder_adapters(state: Any) -> list[Any]:
    """Build the adapters every feeder is configured with, feeding the app's pipeline; they
    are registered in ``state.adapters`` so the feeder status shows their counters. A feeder
    whose configuration cannot load is logged and skipped: the service still starts."""
    from sqlalchemy import select

    from adapters import AdapterError, adapter_class
    from adapters.sinks import PipelineSink
    from service.tables import FeederRow

    built = []
    with state.sessions() as session:
        feeders = list(session.scalars(select(FeederRow).where(FeederRow.adapters.is_not(None))))
    for feeder in feeders:
        for spec in feeder.adapters or []:
            try:
                cls: Any = adapter_class(spec["type"])
                adapter = cls(PipelineSink(state.pipeline),
                              config={**spec["config"], "feeder_id": feeder.id})
            except (AdapterError, KeyError, TypeError) as error:
                log.error("feeder %s: adapter %s not started: %s", feeder.id, spec, error)
                continue
            state.adapters.setdefault(feeder.id, []).append(adapter)
            built.append(adapter)
    return built
