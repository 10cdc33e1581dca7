"""History commands: ``export`` (CSV of a window), ``db prune`` (retention), ``db backup``."""

from __future__ import annotations

import argparse
import sys
from datetime import timedelta

from core.clock import iso_z, now_us
from service.api.params import EXPORT_MAX_BUCKETS, bucketing, time_window
from service.history.backup import backup_sqlite
from service.history.export import readings_export
from service.history.retention import LevelReport, maintain
from service.runtime import build_runtime
from service.settings import Settings, load_settings


def run(args: argparse.Namespace) -> int:
    """``plugwatch export``: stream the CSV to ``--output`` or stdout."""
    runtime = build_runtime(load_settings(), alarms=False)
    try:
        start_us, end_us = time_window(args.start, args.end, timedelta(hours=1))
        width_us, anchor = bucketing(args.bucket, args.align, start_us, end_us,
                                     EXPORT_MAX_BUCKETS, field="--align")
        with runtime.sessions() as session:
            body = readings_export(session, runtime.engine, args.feeder_id, args.channel,
                                   start_us, end_us, width_us, channel_field="--channel",
                                   align=anchor)
        out = open(args.output, "wb") if args.output else sys.stdout.buffer  # noqa: SIM115
        try:
            for chunk in body:
                out.write(chunk)
        finally:
            if args.output:
                out.close()
    finally:
        runtime.close()
    return 0


def database(settings: Settings, args: argparse.Namespace) -> int:
    """``plugwatch db prune [--dry-run]`` and ``plugwatch db backup FILE``."""
    if args.action == "backup":
        size = backup_sqlite(settings.resolved_database_url, args.file, overwrite=args.force)
        print(f"backed up to {args.file} ({size:,} bytes)")
        return 0
    runtime = build_runtime(settings, alarms=False)
    try:
        reports = maintain(runtime.engine, settings.retention_days, now_us(),
                           dry_run=args.dry_run)
    finally:
        runtime.close()
    print("\n".join(report_lines(reports, args.dry_run)))
    return 0


def report_lines(reports: list[LevelReport], dry_run: bool) -> list[str]:
    """One line per level: its cut-off and what went (or would go)."""
    verb = "would delete" if dry_run else "deleted"
    lines = []
    for r in reports:
        if r.cutoff_us is None:
            lines.append(f"{r.level:>4}: kept for ever")
            continue
        line = f"{r.level:>4}: before {iso_z(r.cutoff_us)}: {verb} {r.rows:,} rows"
        if r.partitions:
            line += f" ({len(r.partitions)} partitions: {', '.join(r.partitions)})"
        if not dry_run and r.steps:
            line += f" in {r.steps} steps, longest {r.longest_step_ms:.1f} ms"
        lines.append(line)
    return lines


__all__ = ["database", "report_lines", "run"]
