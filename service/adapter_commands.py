"""CLI commands that run adapters: ``simulate``, ``replay``, ``ingest can``.

Each adapter feeds either the local database's ingest pipeline (no ``--url``) or a remote
service over HTTP (``--url`` and an ``ingest`` key), spooling while it is unreachable.
"""

from __future__ import annotations

import argparse
import json
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from adapters.base import AdapterConfigError, Reading, Sink


def add_parsers(commands: Any) -> None:
    """Add the adapter commands to the ``plugwatch`` parser."""
    simulate = commands.add_parser("simulate", help="run the simulated plant feed")
    simulate.add_argument("--scenario", default="steady", help="see docs/simulator.md")
    simulate.add_argument("--via", choices=("http", "can", "local"), default="local",
                          help="post over HTTP, send CAN frames, or write the local database")
    simulate.add_argument("--duration-s", type=float, default=600.0, help="simulated time [s]")
    simulate.add_argument("--speed", type=float, default=1.0,
                          help="simulated seconds per wall second (0: as fast as possible)")
    simulate.add_argument("--seed", type=int, default=0)
    simulate.add_argument("--feeder-id", type=int, default=1)
    _target_arguments(simulate)
    _can_arguments(simulate)

    replay = commands.add_parser("replay", help="replay a recorded CAN log")
    replay.add_argument("file", type=Path, help=".log .asc .blf .csv .trc (optionally .gz)")
    replay.add_argument("--speed", type=float, default=1.0,
                        help="1: recorded pace; 10: ten times faster; 0: as fast as possible")
    _target_arguments(replay)
    _can_arguments(replay)

    ingest = commands.add_parser("ingest", help="run an adapter against a service")
    ingest.add_argument("adapter", choices=("can",))
    _target_arguments(ingest)
    _can_arguments(ingest)


def _target_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", help="remote service, e.g. http://127.0.0.1:8000")
    parser.add_argument("--key", help="API key with the ingest scope (with --url)")
    parser.add_argument("--spool", type=Path, default=Path("spool"),
                        help="where readings wait while the service is unreachable")


def _can_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--can-config", type=Path, help="CAN config JSON (docs/can.md); "
                        "default: the demo feeder's drive on the DBC")
    parser.add_argument("--can-interface", help="override: virtual, socketcan, udp_multicast")
    parser.add_argument("--can-channel", help="override: can0, a virtual bus, 239.x group")


def can_config(args: argparse.Namespace, feeder_id: int = 1) -> Any:
    from adapters.can import CanConfig
    from adapters.sim_can import demo_can_config

    if args.can_config:
        try:
            data = json.loads(args.can_config.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as error:
            raise AdapterConfigError(f"{args.can_config}: cannot read CAN config ({error})") \
                from None
    else:
        data = demo_can_config(feeder_id)
    if args.can_interface:
        data["interface"] = args.can_interface
    if args.can_channel:
        data["channel"] = args.can_channel
    return CanConfig.from_dict(data)


def make_sink(args: argparse.Namespace) -> Sink:
    """HTTP with a spool when ``--url`` is given; the local ingest pipeline otherwise."""
    from adapters.sinks import HttpSink, PipelineSink

    if args.url:
        if not args.key:
            raise AdapterConfigError("--key: an API key with the ingest scope is required "
                                     "with --url")
        return HttpSink(args.url, args.key, args.spool)
    from service.alarms.engine import AlarmEngine
    from service.commands import load_settings
    from service.db import check_schema, make_engine
    from service.ingest import IngestPipeline

    settings = load_settings()
    engine = make_engine(settings.resolved_database_url)
    check_schema(engine)
    pipeline = IngestPipeline(engine, max_batch=settings.max_batch_readings,
                              future_tolerance_s=settings.future_tolerance_s)
    if settings.alarms_enabled:
        pipeline.hooks.append(AlarmEngine())
    return PipelineSink(pipeline)


class CanSendSink:
    """Send readings as DBC-encoded frames on a bus (the simulator's ``--via can``)."""

    def __init__(self, config: Any) -> None:
        import can

        from adapters.sim_can import FrameEncoder

        self.encoder = FrameEncoder(config)
        kwargs = config.bus_kwargs([])
        if config.interface == "virtual":
            # keep the simulated time on the frames: a virtual bus would stamp them on send,
            # squeezing a faster-than-real-time run into a few wall seconds
            kwargs.setdefault("preserve_timestamps", True)
        self.bus = can.Bus(**kwargs)

    def close(self) -> None:
        self.bus.shutdown()

    def __call__(self, readings: Sequence[Reading]) -> None:
        for frame in self.encoder.frames(readings):
            self.bus.send(frame)


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    if args.command == "simulate":
        adapter = _simulator(args)
    elif args.command == "replay":
        from adapters.replay import ReplayAdapter

        if not args.file.is_file():
            raise AdapterConfigError(f"{args.file}: no such file")
        adapter = ReplayAdapter(make_sink(args), path=args.file, can_config=can_config(args),
                                speed=args.speed, progress=True)
    else:
        from adapters.can import CanAdapter

        adapter = CanAdapter(make_sink(args), config=can_config(args))
    try:
        counters = adapter.run(stop)
    except KeyboardInterrupt:
        stop.set()
        counters = adapter.counters
    finally:
        close = getattr(adapter.sink, "close", None)
        if close is not None:
            close()
    print(json.dumps({k: v for k, v in sorted(counters.items())}))
    return 0


def _simulator(args: argparse.Namespace) -> Any:
    from adapters.simulator import PlantConfig, SimulatorAdapter

    config = PlantConfig(feeder_id=args.feeder_id, seed=args.seed)
    sink: Sink = (CanSendSink(can_config(args, args.feeder_id)) if args.via == "can"
                  else make_sink(args))
    return SimulatorAdapter(sink, config=config, scenario=args.scenario,
                            duration_s=args.duration_s, speed=args.speed)
