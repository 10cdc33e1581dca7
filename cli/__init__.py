"""The ``plugwatch`` command line: the model's commands, the service's, the adapters'.

Every bad input exits with code 2 and one line on stderr naming the field and the reason.
A command's module is imported only when that command runs (a lazy name → module table, as
the adapter registry), so ``plugwatch predict`` never loads the web stack.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence
from typing import cast

from cli.errors import EXIT_USAGE
from cli.parser import build_parser
from core.errors import PlugWatchError
from model import ModelError

COMMANDS: dict[str, str] = {
    "predict": "cli.model_commands", "plot": "cli.plot_command",
    "sweep": "cli.model_commands", "bench": "cli.bench_command",
    "serve": "cli.service_commands", "db": "cli.service_commands",
    "dispatch": "cli.service_commands", "keys": "cli.service_commands",
    "simulate": "cli.adapter_commands", "replay": "cli.adapter_commands",
    "ingest": "cli.adapter_commands", "export": "cli.history_commands",
}
"""Command → the module whose ``run(args)`` carries it out"""


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        module = importlib.import_module(COMMANDS[args.command])
        run = cast(Callable[..., int], module.run)
        return run(args)
    except (ModelError, PlugWatchError) as error:
        print(f"plugwatch: error: {error}", file=sys.stderr)
        return EXIT_USAGE


__all__ = ["COMMANDS", "main"]
