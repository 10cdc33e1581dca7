"""``plugwatch bench TARGET``: run a benchmark script from the source tree's ``bench/``."""

from __future__ import annotations

import argparse
import runpy
from pathlib import Path

from cli.errors import CliError
from cli.parser import BENCHES


def run(args: argparse.Namespace) -> int:
    """Run ``bench/<script>``'s ``main`` with ``--quick`` and ``--out`` passed on."""
    script = Path(__file__).resolve().parents[1] / "bench" / BENCHES[args.target]
    if not script.is_file():
        raise CliError(f"{script}: benchmark script not found (run from a source checkout)")
    main = runpy.run_path(str(script))["main"]
    argv = (["--quick"] if args.quick else []) + (["--out", str(args.out)] if args.out else [])
    return int(main(argv))
