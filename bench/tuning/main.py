"""Alarm tuning chart: detection delay against false alarms as on-delay and deadband vary, on
the material-wander baseline, through the service's own evaluator (study: ``study.py``, chart:
``plot.py``, page: ``report.py``; the runs: ``runs.py``).

Writes ``tuning_chart.png``, ``tuning_chart.csv`` and ``tuning_chart.md`` to ``--out``
(default ``docs/benchmarks``)::

    python bench/tuning/main.py [--quick] [--out DIR] [--seeds N] [--jobs N]
    plugwatch bench tuning [--quick] [--out DIR]

Default: 20 seeds × 10 settings (every rule's default among them), about 10 minutes on 2
shared cores; ``--quick``: 2 seeds of 10 h × 2 settings (under a minute; a smoke test).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/tuning/main.py``
    sys.path.insert(0, str(REPO_ROOT))

from bench.tuning.plot import plot  # noqa: E402
from bench.tuning.report import recommendations, write_csv, write_markdown  # noqa: E402
from bench.tuning.runs import DAY_S  # noqa: E402
from bench.tuning.study import Config, Study, run_all  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
PNG_NAME, CSV_NAME, MD_NAME = "tuning_chart.png", "tuning_chart.csv", "tuning_chart.md"


def parse_args(argv: list[str] | None) -> tuple[Config, Path]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help="2 seeds of 10 h, 2 settings (a smoke test)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"output directory (default: {DEFAULT_OUT})")
    parser.add_argument("--seeds", type=int, default=None, help="seeds (feeders)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="worker processes (default: os.cpu_count())")
    args = parser.parse_args(argv)
    if args.seeds is not None and args.seeds < 1:
        parser.error("--seeds must be >= 1")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        return Config(True, args.seeds or 2, 10 * 3600.0, (0.0, 10.0), (0.02,), 2,
                      max(1, args.jobs)), out
    return Config(False, args.seeds or 20, DAY_S, (0.0, 2.0, 5.0, 10.0, 30.0), (0.02, 0.05), 5,
                  max(1, args.jobs)), out


def main(argv: list[str] | None = None) -> int:
    cfg, out = parse_args(argv)
    begun = time.perf_counter()
    found = run_all(cfg)
    study = Study(cfg, found.rows, found.glitches, time.perf_counter() - begun)
    command = "plugwatch bench tuning" + (" --quick" if cfg.quick else "")
    write_csv(study.rows, out / CSV_NAME)
    plot(study, out / PNG_NAME)
    write_markdown(study, command, PNG_NAME, CSV_NAME, out / MD_NAME)
    for line in recommendations(study):
        print(line)
    print(f"wrote {PNG_NAME}, {CSV_NAME}, {MD_NAME} to {out} in {study.seconds:.0f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
