"""The composition root: settings → engine → ingest pipeline → hooks, assembled in one place.

The FastAPI app, ``plugwatch serve`` and its background work, every CLI command and the
benchmarks build their parts through :func:`build_runtime`, so they agree on the engine's
options (the SQLite busy timeout), the batch limit and whether alarms run.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from sqlalchemy import Engine, event, select
from sqlalchemy.orm import Session, sessionmaker

from adapters import Adapter, AdapterError, AdapterPolicy, adapter_class
from service.alarms.engine import AlarmEngine
from service.db import check_schema, make_engine, session_factory
from service.events import EventHub
from service.feeder_reads import FeederReads
from service.history.rollups import RollupHook
from service.ingest import IngestPipeline
from service.integrations.metrics import MeteredPipeline
from service.settings import Settings, load_settings
from service.sinks import PipelineSink
from service.tables import FeederRow
from service.webhooks.dispatcher import DispatchConfig

log = logging.getLogger("plugwatch.runtime")


@dataclass
class Runtime:
    """What a process holds for its lifetime: one engine, one pipeline, the adapters it runs."""

    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    pipeline: IngestPipeline
    adapters: dict[int, list[Adapter]] = field(default_factory=dict)
    """Adapters this process runs, by feeder id (their counters show in the feeder status)"""
    events: EventHub | None = None
    """The live event hub (``GET /v1/events``), fed by the pipeline after each commit"""
    feeder_reads: FeederReads | None = None

    @property
    def reads(self) -> FeederReads:
        """The cached prediction and status reads, made on first use"""
        if self.feeder_reads is None:
            self.feeder_reads = FeederReads(self.sessions, self.adapters,
                                            self.settings.cache_ttl_s)
        return self.feeder_reads

    @property
    def hub(self) -> EventHub:
        """The event hub, made on first use for a runtime assembled by hand"""
        if self.events is None:
            hub = self.events = EventHub(self.sessions)
            self.pipeline.after_commit.append(hub.readings)
            # an action endpoint, the wall-clock tick, an OPC UA acknowledge: any session of
            # this process that commits may have written journal rows; read them at once
            event.listen(self.sessions, "after_commit", lambda _session: hub.poke())
        return self.events

    def sink(self) -> PipelineSink:
        """An in-process sink into this runtime's pipeline, for an adapter to feed."""
        return PipelineSink(self.pipeline)

    @property
    def adapter_policy(self) -> AdapterPolicy:
        """What a feeder's adapter configuration may reach (the DBC directory)."""
        return AdapterPolicy(dbc_dir=self.settings.can_dbc_dir)

    def close(self) -> None:
        if self.events is not None:
            self.events.stop()
        self.engine.dispose()


def build_runtime(settings: Settings | None = None, *, require_schema: bool = True,
                  alarms: bool | None = None) -> Runtime:
    """Assemble the runtime for ``settings`` (default: the ``PLUGWATCH_*`` environment).

    ``require_schema`` refuses a database whose schema is not at head (``plugwatch db``
    commands turn it off); ``alarms`` overrides ``settings.alarms_enabled``.
    """
    settings = settings or load_settings()
    engine = make_engine(settings.resolved_database_url, settings.sqlite_busy_timeout_s,
                         settings.sqlite_synchronous)
    if require_schema:
        try:
            check_schema(engine)
        except Exception:
            engine.dispose()
            raise
    pipeline = MeteredPipeline(engine, max_batch=settings.max_batch_readings,
                               future_tolerance_s=settings.future_tolerance_s)
    if settings.alarms_enabled if alarms is None else alarms:
        pipeline.hooks.append(AlarmEngine())
    pipeline.hooks.append(RollupHook())
    runtime = Runtime(settings, engine, session_factory(engine), pipeline)
    runtime.hub  # noqa: B018 - made here, so every batch of this process reaches it
    return runtime


def dispatch_config(settings: Settings) -> DispatchConfig:
    """The webhook dispatcher's configuration from the ``PLUGWATCH_WEBHOOK_*`` settings."""
    return DispatchConfig(timeout_s=settings.webhook_timeout_s,
                          schedule_s=settings.webhook_schedule,
                          jitter_fraction=settings.webhook_jitter_fraction,
                          wake_on_commit=settings.webhook_wake_on_commit,
                          destinations=settings.webhook_destinations)


def start_feeder_adapters(runtime: Runtime) -> list[Adapter]:
    """Build the adapters every feeder is configured with, each feeding the runtime's pipeline
    through the adapter registry, and register them in ``runtime.adapters``. A feeder whose
    configuration cannot load is logged and skipped: the service still starts."""
    built = []
    with runtime.sessions() as session:
        feeders = list(session.scalars(select(FeederRow).where(FeederRow.adapters.is_not(None))))
    for feeder in feeders:
        for spec in feeder.adapters or []:
            try:
                adapter = adapter_class(spec["type"]).from_config(
                    runtime.sink(), {**spec["config"], "feeder_id": feeder.id},
                    runtime.adapter_policy)
            except (AdapterError, KeyError, TypeError) as error:
                log.error("feeder %s: adapter %s not started: %s", feeder.id, spec, error)
                continue
            runtime.adapters.setdefault(feeder.id, []).append(adapter)
            built.append(adapter)
    return built
