"""CLI commands that run adapters: ``simulate``, ``replay``, ``ingest can``.

Each adapter feeds either the local database's ingest pipeline (no ``--url``) or a remote
service over HTTP (``--url`` and an ``ingest`` key), spooling while it is unreachable. At the
end each prints what the adapter saw and what became of its readings (the sink's ``stored``,
``duplicates``, ``conflicts``, ``rejected``, ``spooled``), and exits 1 when any reading was
rejected, still waits in the spool, or the log could not be read to its end.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from collections import Counter

from adapters.base import SINK_SUMMARY, Adapter, AdapterConfigError, AdapterPolicy, Sink
from adapters.can import CanAdapter, CanConfig
from adapters.replay import ReplayAdapter
from adapters.sim_can import CanSendSink, demo_can_config
from adapters.simulator import PlantConfig, SimulatorAdapter
from adapters.sinks import HttpSink
from service.runtime import build_runtime
from service.settings import load_settings
from service.sinks import PipelineSink

EXIT_INCOMPLETE = 1
"""Exit code when readings were rejected, left in the spool, or left unread in the log"""
UNREAD = ("log_read_errors",)
"""Adapter counters that mean the input was not read to its end"""


def can_config(args: argparse.Namespace, feeder_id: int = 1) -> CanConfig:
    """The CAN configuration the command line names (default: the demo drive on the DBC)."""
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
    return CanConfig.from_dict(data, AdapterPolicy(dbc_dir=load_settings().can_dbc_dir))


def make_sink(args: argparse.Namespace) -> Sink:
    """HTTP with a spool when ``--url`` is given; the local database's pipeline otherwise."""
    if args.url:
        if not args.key:
            raise AdapterConfigError("--key: an API key with the ingest scope is required "
                                     "with --url")
        return HttpSink(args.url, args.key, args.spool)
    return build_runtime().sink()


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    adapter: Adapter
    if args.command == "simulate":
        adapter = _simulator(args)
    elif args.command == "replay":
        if not args.file.is_file():
            raise AdapterConfigError(f"{args.file}: no such file")
        adapter = ReplayAdapter(make_sink(args), path=args.file, can_config=can_config(args),
                                speed=args.speed, progress=True)
    else:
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
    return report(counters, adapter.sink)


def report(counters: Counter[str], sink: Sink) -> int:
    """Print the adapter's and the sink's counters; the exit code says whether every reading
    read reached the service."""
    summary = sink.summary() if isinstance(sink, HttpSink | PipelineSink) else {}
    outcome = {name: summary.get(name, 0) for name in SINK_SUMMARY} if summary else {}
    print(json.dumps({"adapter": dict(sorted(counters.items())), "sink": outcome}))
    missing = []
    if outcome.get("rejected"):
        missing.append(f"{outcome['rejected']} readings rejected")
    if outcome.get("spooled"):
        missing.append(f"{outcome['spooled']} readings still in the spool (sent on the next run)")
    if any(counters[k] for k in UNREAD):
        missing.append("the log could not be read to its end")
    if missing:
        print(f"plugwatch: incomplete: {'; '.join(missing)}", file=sys.stderr)
        return EXIT_INCOMPLETE
    return 0


def _simulator(args: argparse.Namespace) -> SimulatorAdapter:
    config = PlantConfig(feeder_id=args.feeder_id, seed=args.seed)
    sink: Sink = (CanSendSink(can_config(args, args.feeder_id)) if args.via == "can"
                  else make_sink(args))
    return SimulatorAdapter(sink, config=config, scenario=args.scenario,
                            duration_s=args.duration_s, speed=args.speed)
