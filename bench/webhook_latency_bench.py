"""Webhook latency benchmark: reading committed → webhook sent, the dispatcher woken by the
outbox commit against the same dispatcher polling only, in one run, on SQLite and PostgreSQL.

Each of the four cases (engine × mode) is ``bench/alarm_bench.py``'s latency run: a real
``plugwatch serve --demo --simulate none`` subprocess on a fresh database with the in-process
dispatcher, a real receiver thread, one crossing screw-torque reading per ``POST /v1/readings``
(``activated`` and ``returned_to_normal`` alternate), each POST after the previous webhook
arrived and a random pause in [0, 0.2 s), so transitions fall at random phases of the poll.
Latency is the webhook's arrival at the receiver minus the POST's response (the batch, with its
outbox row, committed before the response). "wake-up" is the default
(``PLUGWATCH_WEBHOOK_WAKE_ON_COMMIT=true``: NOTIFY on PostgreSQL, the in-process signal on
SQLite); "poll only" sets it false, leaving the 0.2 s poll, the baseline.

Writes ``webhook_latency_bench.csv`` and ``.md`` to ``--out`` (default ``docs/benchmarks``)::

    python bench/webhook_latency_bench.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import platform
import sqlite3
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/webhook_latency_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

from bench.alarm_bench import (  # noqa: E402
    POLL_S,
    Config,
    LatencyResult,
    git_revision,
    postgres_version,
    run_latency,
)
from bench.ingest_bench import postgres_database  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
STEM = "webhook_latency_bench"
TRANSITIONS = 150
QUICK_TRANSITIONS = 20
WARMUP = 4
TARGET_P99_MS = 100.0
"""Reading committed → webhook sent, 99th percentile, with the wake-up [ms] (issue 11)"""
MODES = {"wake-up": "true", "poll only": "false"}
"""Mode → PLUGWATCH_WEBHOOK_WAKE_ON_COMMIT"""


@dataclass(frozen=True)
class Case:
    engine: str
    mode: str
    result: LatencyResult


def run(transitions: int, root: Path) -> tuple[list[Case], dict[str, str]]:
    cfg = Config(quick=False, out_dir=root, transitions=transitions, warmup_transitions=WARMUP,
                 batches=0)
    cases = []
    versions = {"sqlite": f"SQLite {sqlite3.sqlite_version}", "postgresql": postgres_version()}
    for engine in ("sqlite", "postgresql"):
        for mode, wake in MODES.items():
            print(f"{engine}, {mode}: {transitions} transitions ...", flush=True)
            data_dir = root / f"{engine}-{wake}"
            env = {"PLUGWATCH_WEBHOOK_WAKE_ON_COMMIT": wake}
            if engine == "sqlite":
                result = run_latency(engine, f"sqlite:///{data_dir / 'plugwatch.db'}",
                                     data_dir, cfg, env)
            else:
                with postgres_database() as url:
                    result = run_latency(engine, url, data_dir, cfg, env)
            cases.append(Case(engine, mode, result))
    return cases, versions


def row(case: Case) -> list[str]:
    stats = case.result.latency
    to_send = case.result.to_send
    return [case.engine, case.mode, str(stats.count), str(len(case.result.lost)),
            f"{stats.p(50):.1f}", f"{stats.p(90):.1f}", f"{stats.p(99):.1f}", f"{stats.max:.1f}",
            f"{to_send.p(50):.1f}", f"{to_send.p(99):.1f}"]


HEADER = ["engine", "mode", "transitions", "lost", "p50 [ms]", "p90 [ms]", "p99 [ms]",
          "max [ms]", "to send p50 [ms]", "to send p99 [ms]"]
"""to send: the POST's response → the dispatcher starts the request (its delivery log): the
wait for the wake-up or the poll and the claim"""


def ratios(cases: list[Case]) -> list[str]:
    lines = []
    for engine in ("sqlite", "postgresql"):
        by_mode = {c.mode: c.result.latency for c in cases if c.engine == engine}
        wake, poll = by_mode["wake-up"], by_mode["poll only"]
        met = "met" if wake.p(99) <= TARGET_P99_MS and not any(
            c.result.lost for c in cases if c.engine == engine) else "NOT met"
        lines.append(f"- {engine}: p99 {wake.p(99):.1f} ms with the wake-up against "
                     f"{poll.p(99):.1f} ms polling only ({poll.p(99) / wake.p(99):.1f}× "
                     f"shorter); p50 {wake.p(50):.1f} against {poll.p(50):.1f} ms. Target "
                     f"p99 ≤ {TARGET_P99_MS:g} ms: **{met}**.")
    return lines


def write(cases: list[Case], versions: dict[str, str], out: Path, started: dt.datetime,
          transitions: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with (out / f"{STEM}.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(HEADER)
        writer.writerows(row(c) for c in cases)
    table = ["| " + " | ".join(HEADER) + " |", "|" + " --- |" * len(HEADER)]
    table += ["| " + " | ".join(row(c)) + " |" for c in cases]
    text = [
        "# Webhook latency: woken by the commit against polling", "",
        f"Run {started:%Y-%m-%d %H:%M} UTC, revision `{git_revision()}`, "
        f"`python bench/webhook_latency_bench.py`; machine: {platform.machine()}, "
        f"{platform.system()} {platform.release()}, Python {platform.python_version()}, "
        f"{versions['sqlite']}, {versions['postgresql']}; 2 cores shared with other work, so "
        "compare the modes within this run.", "",
        f"Reading committed → webhook request at the receiver, {transitions} transitions per "
        f"case (after {WARMUP} warm-up ones), poll interval {POLL_S:g} s in both modes. "
        "Method: the module docstring of `bench/webhook_latency_bench.py` (the latency run "
        "of `bench/alarm_bench.py`, with `PLUGWATCH_WEBHOOK_WAKE_ON_COMMIT` true or false). "
        "*to send*: the POST's response → the dispatcher starts the request (its delivery "
        "log; the server's clock): the wait for the wake-up or the poll, and the claim.", "",
        *table, "", *ratios(cases), "",
        "With the wake-up what is left is the claim transaction, the POST itself and the "
        "delivery log; the poll stays as the fallback (retries that fell due, a dispatcher in "
        "another process on SQLite, a lost LISTEN connection).", "",
    ]
    (out / f"{STEM}.md").write_text("\n".join(text))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="20 transitions per case")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    transitions = QUICK_TRANSITIONS if args.quick else TRANSITIONS
    started = dt.datetime.now(dt.UTC)
    with tempfile.TemporaryDirectory(prefix="plugwatch-webhook-bench-") as tmp:
        cases, versions = run(transitions, Path(tmp))
    write(cases, versions, args.out, started, transitions)
    print("\n".join(["\t".join(HEADER)] + ["\t".join(row(c)) for c in cases]))
    print("\n".join(ratios(cases)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
