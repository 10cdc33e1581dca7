"""The service's commands: ``serve``, ``db``, ``keys``, ``dispatch``."""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import signal
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from datetime import datetime
from types import FrameType
from typing import Any

import uvicorn
from fastapi import FastAPI
from sqlalchemy.engine import make_url

from adapters.simulator import PlantConfig, SimulatorAdapter, scenario_named
from cli.errors import CliError
from cli.history_commands import database as history_database
from core.clock import now_us
from core.collector import tune_for_batches
from service.api.app import create_app
from service.auth import create_key, find_key, list_keys, revoke
from service.background import Background
from service.db import current_revision, downgrade, is_sqlite, upgrade
from service.demo import seed_demo
from service.integrations.startup import (
    integration_servers,
    per_process_workers,
    startup_lines,
)
from service.runtime import Runtime, build_runtime, dispatch_config, start_feeder_adapters
from service.schemas import KeyPublic
from service.settings import Settings, check_bind, load_settings
from service.webhooks.worker import run_dispatch

DEMO_SEGMENT_S = 3600.0
"""The demo simulator runs its scenario in one-hour segments, one after another [s]"""
SIMULATE_ENV = "PLUGWATCH_SERVE_WORKER_SIMULATE"
"""How ``serve --workers N`` tells its workers the demo simulator's scenario ('none': off)"""
LOG_CONFIG: dict[str, Any] = copy.deepcopy(uvicorn.config.LOGGING_CONFIG)
LOG_CONFIG["loggers"]["plugwatch"] = {"handlers": ["default"], "level": "INFO"}
"""uvicorn's logging, plus the service's own lines (which process leads, background failures)"""


def run(args: argparse.Namespace) -> int:
    """Carry out ``serve``, ``db``, ``keys`` or ``dispatch``."""
    settings = load_settings()
    if args.command == "db":
        return database(settings, args)
    if args.command == "serve" and args.workers > 1 and is_sqlite(
            settings.resolved_database_url):
        raise CliError(f"--workers {args.workers} needs PostgreSQL: SQLite has one writer, so "
                       "one process serves it (set PLUGWATCH_DATABASE_URL=postgresql+psycopg://"
                       "...)")
    runtime = build_runtime(settings)
    try:
        if args.command == "keys":
            return keys(runtime, args)
        if args.command == "dispatch":
            return dispatch(runtime, args)
        return serve(runtime, args)
    finally:
        runtime.close()


def database(settings: Settings, args: argparse.Namespace) -> int:
    if args.action in ("prune", "backup"):
        return history_database(settings, args)
    url = settings.resolved_database_url
    if args.action == "upgrade":
        upgrade(url, args.revision or "head")
    elif args.action == "downgrade":
        downgrade(url, args.revision or "base")
    runtime = build_runtime(settings, require_schema=False)
    try:
        revision = current_revision(runtime.engine)
    finally:
        runtime.close()
    print(f"database schema at {revision or 'base'} "
          f"({make_url(url).render_as_string(hide_password=True)})")
    return 0


def keys(runtime: Runtime, args: argparse.Namespace) -> int:
    """``keys create`` prints the new key (once); ``list`` every key without its secret;
    ``revoke`` stops one at once."""
    with runtime.sessions() as session:
        if args.action == "create":
            expires_us = (now_us() + round(args.expires_in_days * 86_400e6)
                          if args.expires_in_days else None)
            print(create_key(session, args.name, args.scope, runtime.settings.secret_key,
                             expires_us))
        elif args.action == "list":
            listed = list_keys(session)
            print(json.dumps([k.model_dump(mode="json") for k in listed], indent=2)
                  if args.json else key_table(listed))
        else:
            revoked = revoke(session, find_key(session, args.key))
            print(f"revoked {revoked.prefix} ({revoked.name}) at {revoked.revoked_at}")
        session.commit()
    return 0


def key_table(listed: list[KeyPublic]) -> str:
    """Keys as a table for people (times in UTC, to the minute)."""
    def at(moment: datetime | None) -> str:
        return moment.strftime("%Y-%m-%d %H:%M") if moment is not None else "-"

    rows = [("id", "prefix", "name", "scopes", "created", "last used", "expires", "status")]
    rows += [(str(k.id), k.prefix, k.name, ",".join(k.scopes), at(k.created_at),
              at(k.last_used_at), at(k.expires_at),
              "active" if k.active else ("revoked" if k.revoked_at else "expired"))
             for k in listed]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip()
                     for r in rows)


def serve(runtime: Runtime, args: argparse.Namespace) -> int:
    settings = runtime.settings
    host, port = args.host or settings.host, args.port or settings.port
    check_bind(settings, host)
    simulate = args.simulate if args.demo else "none"
    if simulate != "none":
        scenario_named(simulate)  # a bad name fails now, with the known names
    if args.demo:
        key = seed_demo(runtime)
        print(f"PlugWatch control room: open http://{host}:{port}/ and sign in with this key")
        print(f"admin API key (shown once): {key}")
        print(f"API docs: http://{host}:{port}/docs   try: curl -H 'Authorization: Bearer "
              f"{key}' http://{host}:{port}/v1/feeders")
    for line in startup_lines(settings, f"http://{host}:{port}"):
        print(line, flush=True)
    if args.workers > 1:
        # each worker builds its own runtime from the environment (uvicorn spawns them)
        os.environ[SIMULATE_ENV] = simulate
        uvicorn.run(f"{__name__}:worker_app", factory=True, workers=args.workers, host=host,
                    port=port, log_level="info", log_config=LOG_CONFIG,
                    timeout_graceful_shutdown=SHUTDOWN_GRACE_S)
        return 0
    app = create_app(runtime)
    background = start_background(runtime, simulate)
    try:
        _Server(uvicorn.Config(app, host=host, port=port, log_level="info", log_config=LOG_CONFIG,
                               timeout_graceful_shutdown=SHUTDOWN_GRACE_S), runtime).run()
    finally:
        background.stop()
    return 0


SHUTDOWN_GRACE_S = 10
"""How long a stopping server waits for open requests before it cancels them [s]"""


class _Server(uvicorn.Server):
    """uvicorn's server, ending the event streams when it is told to stop: they would
    otherwise hold a graceful shutdown open until they time out."""

    def __init__(self, config: uvicorn.Config, runtime: Runtime) -> None:
        super().__init__(config)
        self.runtime = runtime

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        self.runtime.hub.end_streams()
        super().handle_exit(sig, frame)


def worker_app() -> FastAPI:
    """One worker process of ``plugwatch serve --workers N`` (uvicorn calls this factory in
    each): its own runtime, and its background work started and stopped with the app."""
    runtime = build_runtime()
    app = create_app(runtime)
    simulate = os.environ.get(SIMULATE_ENV, "none")

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        background = start_background(runtime, simulate)
        try:
            yield
        finally:
            background.stop()
            runtime.close()

    app.router.lifespan_context = lifespan
    return app


def start_background(runtime: Runtime, simulate: str) -> Background:
    """The process's background work (the cluster's jobs while it leads, its own always)."""
    background = Background(runtime)
    background.start(cluster=lambda: cluster_jobs(runtime, simulate),
                     per_process=per_process_workers(runtime))
    tune_for_batches()  # start-up objects frozen, fewer collections: shorter ingest pauses
    return background


def cluster_jobs(runtime: Runtime, simulate: str) -> list[Callable[[threading.Event], object]]:
    """What runs once per cluster besides the alarm tick and the dispatcher: the demo simulator,
    the feeder adapters, the integration servers (built when this process starts to lead)."""
    jobs = [demo_simulator(runtime, simulate)] if simulate != "none" else []
    jobs += [adapter.run for adapter in start_feeder_adapters(runtime)]
    return jobs + integration_servers(runtime)


def demo_simulator(runtime: Runtime, scenario: str) -> Callable[[threading.Event], object]:
    """The simulated plant feeding the demo feeder in-process, in real time, until stopped."""
    sink = runtime.sink()

    def run_segments(stop: threading.Event) -> None:
        segment = 0
        while not stop.is_set():
            SimulatorAdapter(sink, config=PlantConfig(seed=segment), scenario=scenario,
                             duration_s=DEMO_SEGMENT_S, speed=1.0).run(stop)
            segment += 1

    print(f"simulated plant: scenario {scenario!r} feeding the demo feeder in real time")
    return run_segments


def dispatch(runtime: Runtime, args: argparse.Namespace) -> int:
    """A standalone webhook dispatcher until SIGTERM / SIGINT."""
    config = dispatch_config(runtime.settings)
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(config)
                 if getattr(args, f.name, None) is not None}
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    run_dispatch(runtime.engine, dataclasses.replace(config, **overrides), stop)
    return 0

