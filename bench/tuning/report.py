"""The tuning study's CSV and Markdown page: how to read the chart, the recommended settings,
the numbers and the method."""

from __future__ import annotations

import csv
import datetime as dt
import math
import os
import platform
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bench.tuning.runs import CALIBRATE_S, FAULTS, SAMPLE_RATE_HZ, onset_s
from bench.tuning.study import (
    CASES,
    FA_TARGET_PER_DAY,
    MIN_ON_DELAY_S,
    RULES,
    Row,
    Study,
)
from service.alarms.rules import DEFAULT_RULES

CSV_FIELDS = ("rule", "fault", "on_delay_s", "deadband", "seeds", "median_delay_s", "p25",
              "p75", "missed_fraction", "false_alarms", "days", "false_alarms_per_day",
              "fa_upper95_per_day")


def write_csv(rows: Sequence[Row], path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_FIELDS)
        for r in rows:
            writer.writerow([r.rule, r.fault, f"{r.on_delay_s:g}", f"{r.deadband:g}", r.seeds,
                             f"{r.median_delay_s:.1f}", f"{r.p25:.1f}", f"{r.p75:.1f}",
                             f"{r.missed_fraction:.3f}", r.false_alarms, f"{r.days:.1f}",
                             f"{r.false_alarms_per_day:.4f}", f"{r.fa_upper_per_day:.4f}"])


def fmt_delay(r: Row) -> str:
    if math.isnan(r.median_delay_s):
        return "missed"
    miss = f", {r.missed_fraction:.0%} missed" if r.missed_fraction else ""
    return f"{r.median_delay_s:.0f} s ({r.p25:.0f}–{r.p75:.0f}){miss}"


def fmt_fa(r: Row) -> str:
    if r.false_alarms == 0:
        return f"0 (< {r.fa_upper_per_day:.2f})"
    return f"{r.false_alarms_per_day:.2f}"


def machine_lines(study: Study, command: str) -> list[str]:
    import matplotlib
    import scipy

    return [
        f"- Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; run: `{command}` "
        f"({study.seconds:.0f} s wall, {study.cfg.jobs} worker process(es))",
        f"- Machine: {platform.platform()}, {platform.machine()}, "
        f"{platform.processor() or 'processor n/a'}, os.cpu_count() = {os.cpu_count()}",
        f"- Python {platform.python_version()}, numpy {np.__version__}, scipy "
        f"{scipy.__version__}, matplotlib {matplotlib.__version__}",
    ]


def recommendations(study: Study) -> list[str]:
    out = []
    for case in CASES:
        d = DEFAULT_RULES[case.rule]
        best = study.recommend(case.rule)
        default = study.row(case.rule, d.on_delay_s, d.deadband)
        text = (f"**on-delay {best.on_delay_s:g} s, deadband {best.deadband:g}**: "
                f"{fmt_delay(best)}, {fmt_fa(best)} false alarms per feeder-day"
                if best else "no setting tried meets the criterion")
        at_default = (f"; the rule's default ({d.on_delay_s:g} s, {d.deadband:g}): "
                      f"{fmt_delay(default)}, {fmt_fa(default)}/day" if default else
                      f"; the rule's default ({d.on_delay_s:g} s, {d.deadband:g}) is not on "
                      "this grid")
        out.append(f"- `{case.rule}` on `{case.fault}`: {text}{at_default}.")
    return out


def table_lines(study: Study) -> list[str]:
    cfg = study.cfg
    lines: list[str] = []
    for db in cfg.deadbands:
        lines += [f"Deadband {db:g} — median delay after the onset [s] / false alarms per "
                  "feeder-day:", "",
                  "| rule | " + " | ".join(f"on {on:g} s" for on in cfg.on_delays_s) + " |",
                  "| --- |" + " --- |" * len(cfg.on_delays_s)]
        for case in CASES:
            cells = []
            for on in cfg.on_delays_s:
                r = study.row(case.rule, on, db)
                if r is None:
                    cells.append("—")
                    continue
                delay = "missed" if math.isnan(r.median_delay_s) else f"{r.median_delay_s:.0f}"
                cells.append(f"{delay} / {r.false_alarms_per_day:.2g}")
            lines.append(f"| {case.rule} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"`sensor_faults` runs (of {cfg.glitch_seeds}) in which the rule went active, by "
              "on-delay:", "",
              "| rule | " + " | ".join(f"on {on:g} s" for on in cfg.on_delays_s) + " |",
              "| --- |" + " --- |" * len(cfg.on_delays_s)]
    for rule in RULES:
        lines.append(f"| {rule} | " + " | ".join(str(study.glitches.get((rule, on), 0))
                                                   for on in cfg.on_delays_s) + " |")
    return [*lines, ""]


def method_lines(study: Study) -> list[str]:
    cfg = study.cfg
    names = list(FAULTS)
    spread = sorted(onset_s(seed, names.index(case.fault), cfg.day_s) / 3600
                    for case in CASES for seed in range(cfg.seeds))
    return [
        f"- **Runs.** {cfg.seeds} seeds, each a feeder: {cfg.day_s / 3600:g} h of the "
        f"simulator's `material_wander` at {SAMPLE_RATE_HZ:g} Hz (internal friction angle and "
        "reactor pressure wandering; docs/simulator.md), the feeder calibrating itself on its "
        f"first {CALIBRATE_S / 60:g} min (`bands.auto_calibrate_s`) and learning its band in "
        "event time, all through `service.alarms.evaluator.Evaluator` as the engine runs it.",
        "- **Faults** start from the same wandering baseline "
        "(`adapters.simulator.on_wandering_baseline`): the evaluator is forked from the "
        "healthy day at the onset, which lies after the band has learned (onsets between "
        f"{spread[0]:.1f} h and {spread[-1]:.1f} h). `densification_seizure`: torque × 25 over "
        "8 min; `starved_feed`: torque to 40 % over 2 min.",
        "- **Settings.** on-delay ∈ {" + ", ".join(f"{x:g}" for x in cfg.on_delays_s)
        + "} s × deadband ∈ {" + ", ".join(f"{x:g}" for x in cfg.deadbands) + "}, set on the "
        "four rules at once through the feeder's `bands`; every run is made again under each "
        "setting (the band's learning depends on when alarms fire, so nothing is replayed).",
        "- **False alarms**: activations of the rule over the healthy day, per feeder-day; an "
        "alarm before a fault's onset is one of them (never a negative delay). With none seen, "
        "the figure in brackets is the one-sided 95 % upper bound (3 / days).",
        "- **Detection delay**: the rule's first activation at or after the onset, minus the "
        "onset. Missed: none within the fault's run; missed seeds are left out of the median "
        "and quartiles.",
        "- **Glitches**: `sensor_faults` at 10 Hz (stuck values, 5 × torque spikes, NaN, "
        f"dropouts), {cfg.glitch_seeds} seeds per on-delay, calibrated on its first 2 min.",
    ]


def write_markdown(study: Study, command: str, png: str, csv_name: str, path: Path) -> None:
    lines = [
        "# Alarm tuning: detection delay against false alarms", "",
        "Generated by `bench/tuning/` (`plugwatch bench tuning`); numbers are from one run on "
        "the machine below.", "", *machine_lines(study, command), "",
        f"![tuning chart]({png})", "",
        "## How to read the chart", "",
        "- One panel per rule. Each line is one deadband; along it the marker (and label) "
        "gives the on-delay. Down is faster detection, left is fewer false alarms. The black "
        "dashed ring is the rule's default, the red ring the recommended setting.",
        "- The x axis is symlog: its leftmost grid line is 0 (no false alarm in the pooled "
        "feeder-days).",
        "- The deadband is a clearing hysteresis: it changes when an active alarm may clear, "
        "never when it first trips, so lines of different deadbands differ through "
        "re-activations after a clear and through what the band learns meanwhile.", "",
        "## Recommended settings", "",
        f"Criterion: on-delay ≥ {MIN_ON_DELAY_S:g} s, nothing missed, at most "
        f"{FA_TARGET_PER_DAY:g} false alarms per feeder-day, no activation on the "
        "`sensor_faults` glitches; then the smallest median delay.", "",
        *recommendations(study), "",
        "## Numbers", "", *table_lines(study),
        f"All rows: [`{csv_name}`]({csv_name}).", "",
        "## Method", "", *method_lines(study), ""]
    path.write_text("\n".join(lines), encoding="utf-8")
