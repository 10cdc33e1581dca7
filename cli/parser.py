"""The ``plugwatch`` argument parser: every command and its options, nothing that runs them."""

from __future__ import annotations

import argparse
from dataclasses import fields
from datetime import datetime
from pathlib import Path
from typing import Any, NoReturn

from cli.errors import EXIT_USAGE
from model import DEMO_VARIANTS, METHODS, SCREW_STARTS, OdeOptions
from service.auth import SCOPES
from service.history.planner import ALIGNMENTS
from service.webhooks.dispatcher import DispatchConfig

BENCHES: dict[str, str] = {"model": "model_bench.py", "ingest": "ingest_bench.py",
                           "can": "can_bench.py", "alarms": "alarm_bench.py",
                           "tuning": "tuning/main.py", "alarm-quality": "alarm_quality.py",
                           "history": "history_bench.py", "replay": "replay_bench.py"}
"""``plugwatch bench TARGET`` → the script in bench/ it runs"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"plugwatch: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="plugwatch", description="PlugWatch: compression screw feeder model "
                     "and monitoring service.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _model_parsers(commands)
    _service_parsers(commands)
    _adapter_parsers(commands)
    _export_parser(commands)
    bench = commands.add_parser("bench", help="run a benchmark")
    bench.add_argument("target", choices=tuple(BENCHES))
    bench.add_argument("--quick", action="store_true", help="fewer repeats and settings")
    bench.add_argument("--out", type=Path, help="output directory (default: docs/benchmarks)")
    return parser


def _model_parsers(commands: Any) -> None:
    predict = commands.add_parser("predict", help="evaluate the model for a scene")
    _scene_arguments(predict)
    predict.add_argument("--format", choices=("json", "table"), default="json")
    predict.add_argument("--method", choices=METHODS, default="closed_form")
    predict.add_argument("--rtol", type=float, default=OdeOptions.rtol,
                         help="relative tolerance of the ode method [-]")

    plot = commands.add_parser("plot", help="draw pressure and torque per length along x")
    _scene_arguments(plot)
    plot.add_argument("-o", "--output", required=True, type=Path, help="PNG file to write")

    sweep = commands.add_parser("sweep", help="the thesis' 27-case sensitivity sweep (3 "
                                "backpressures × 3 pitches × 3 φ_i) over a scene, by default "
                                "the straight demo feeder")
    _scene_arguments(sweep, required=False)
    sweep.add_argument("--format", choices=("table", "json", "csv"), default="table")


def _scene_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    group = parser.add_mutually_exclusive_group(required=required)
    group.add_argument("scene", nargs="?", type=Path, help="scene JSON file (SI units)")
    group.add_argument("--demo", nargs="?", const="straight", choices=DEMO_VARIANTS,
                       help="use the shipped demo feeder: straight (default) or converging "
                       "(a plug converging after the flights, as the thesis' screw)")
    parser.add_argument("--screw-start", choices=SCREW_STARTS,
                        help="the screw section's P_max (Eq. 63): the flight-end pressure "
                        "(MODEL_NOTES, the default) or the peak (thesis §5.1); overrides the "
                        "scene's screw_start")


def _service_parsers(commands: Any) -> None:
    serve = commands.add_parser("serve", help="run the REST service (uvicorn)")
    serve.add_argument("--host", help="bind address (default PLUGWATCH_HOST or 127.0.0.1)")
    serve.add_argument("--port", type=int, help="port (default PLUGWATCH_PORT or 8000)")
    serve.add_argument("--demo", action="store_true",
                       help="seed the demo feeder and feedstock, print a fresh admin key and "
                       "feed the demo feeder from the simulated plant")
    serve.add_argument("--simulate", default="steady", metavar="SCENARIO",
                       help="with --demo: the simulator's scenario (default steady; 'none': "
                       "no simulator)")
    serve.add_argument("--workers", type=_positive_count, default=1,
                       help="uvicorn worker processes sharing the port (default 1; more "
                       "than 1 needs PostgreSQL)")

    db = commands.add_parser("db", help="database schema (Alembic), retention, backup")
    _db_parsers(db.add_subparsers(dest="action", required=True, parser_class=_Parser))

    dispatch = commands.add_parser("dispatch", help="deliver webhooks (a worker beside "
                                   "plugwatch serve); options override the PLUGWATCH_WEBHOOK_* "
                                   "settings")
    for item in fields(DispatchConfig):
        if item.name in ("destinations", "wake_on_commit"):
            continue  # not numbers: PLUGWATCH_WEBHOOK_ALLOW_PRIVATE, ..._WAKE_ON_COMMIT set them
        kind = _seconds_list if item.name == "schedule_s" else type(item.default)
        dispatch.add_argument("--" + item.name.replace("_", "-"), type=kind, dest=item.name,
                              help=f"default: from settings, else {item.default}")

    keys = commands.add_parser("keys", help="API keys: create, list, revoke")
    actions = keys.add_subparsers(dest="action", required=True, parser_class=_Parser)
    create = actions.add_parser("create", help="a new key, printed once")
    create.add_argument("--scope", action="append", required=True, choices=SCOPES,
                        help="read, operate, ingest or admin; repeat for several")
    create.add_argument("--name", default="cli", help="who or what the key is for")
    create.add_argument("--expires-in-days", type=_positive_days, metavar="DAYS",
                        help="the key stops working after this many days [d]; never if absent")
    listing = actions.add_parser("list", help="every key: prefix, name, scopes, created, "
                                 "last used, expiry, revocation (never a secret)")
    listing.add_argument("--json", action="store_true", help="JSON instead of a table")
    revoke = actions.add_parser("revoke", help="revoke a key at once")
    revoke.add_argument("key", help="its prefix (pw_<prefix>_...), the whole key, or its id")


def _positive_count(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: a whole number, 1 or more")
    return int(text)


def _positive_days(text: str) -> float:
    try:
        days = float(text)
    except ValueError:
        days = float("nan")
    if not days > 0 or days == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: a positive number of days")
    return days


def _db_parsers(actions: Any) -> None:
    for name, default in (("upgrade", "head"), ("downgrade", "base")):
        action = actions.add_parser(name, help=f"migrate the schema ({default} by default)")
        action.add_argument("revision", nargs="?", help=f"target revision (default {default})")
    actions.add_parser("current", help="the schema's revision")
    prune = actions.add_parser("prune", help="apply the retention policy now "
                               "(PLUGWATCH_RETENTION_*_DAYS); PostgreSQL: partitions ahead too")
    prune.add_argument("--dry-run", action="store_true", help="show what would be deleted")
    backup = actions.add_parser("backup", help="copy the SQLite database while it is in use "
                                "(online backup API)")
    backup.add_argument("file", type=Path, help="where the copy goes")
    backup.add_argument("--force", action="store_true", help="replace FILE if it exists")


def _export_parser(commands: Any) -> None:
    export = commands.add_parser("export", help="a feeder's readings as CSV (streamed)")
    export.add_argument("--feeder-id", type=int, required=True)
    export.add_argument("--channel", action="append", default=[],
                        help="channel name; repeat for several (default: all)")
    export.add_argument("--start", type=_aware_time, help="ISO 8601 with a zone "
                        "(default: end − 1 h)")
    export.add_argument("--end", type=_aware_time, help="ISO 8601 with a zone (default: now)")
    export.add_argument("--bucket", help="min/max/mean/count per bucket (1s, 1m, 1h); "
                        "raw readings if absent")
    export.add_argument("--align", choices=ALIGNMENTS,
                        help="with --bucket: buckets from --start (default) or on multiples of "
                        "the bucket since 1970-01-01T00:00Z (whole minutes, hours, UTC days)")
    export.add_argument("--format", choices=("csv",), default="csv")
    export.add_argument("-o", "--output", type=Path, help="file to write (default: stdout)")


def _aware_time(text: str) -> datetime:
    try:
        moment = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not an ISO 8601 time") from None
    if moment.tzinfo is None:
        raise argparse.ArgumentTypeError(f"{text!r}: needs a zone, e.g. Z or +01:00")
    return moment


def _seconds_list(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not comma-separated seconds") from None


def _adapter_parsers(commands: Any) -> None:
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
