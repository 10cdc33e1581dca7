"""The tuning chart: one panel per rule, detection delay against false alarms per feeder-day,
one line per deadband, one marker per on-delay; rings on the rule's default and the
recommended setting."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
from matplotlib.lines import Line2D

from bench.tuning.study import CASES, Study
from service.alarms.rules import DEFAULT_RULES

matplotlib.use("Agg")

MARKERS = "os^Dvp*hX<>"


def plot(study: Study, path: Path) -> None:
    cfg, rows = study.cfg, study.rows
    colours = plt.get_cmap("viridis")
    n_db = len(cfg.deadbands)

    def colour(d: int) -> Any:
        return colours(d / max(n_db - 1, 1) * 0.85)

    fig, axes = plt.subplots(1, len(CASES), figsize=(5.0 * len(CASES), 5.2), squeeze=False)
    linthresh = 10 ** math.floor(math.log10(min(1.0 / r.days for r in rows)))
    top = max([r.false_alarms_per_day for r in rows] + [1.0])
    for j, case in enumerate(CASES):
        ax = axes[0][j]
        mine = [r for r in rows if r.rule == case.rule]
        for d, deadband in enumerate(cfg.deadbands):
            line = sorted((r for r in mine if r.deadband == deadband), key=lambda r: r.on_delay_s)
            xs = [r.false_alarms_per_day for r in line]
            ax.plot(xs, [r.median_delay_s for r in line], "-", color=colour(d),
                    lw=1.0 + 2.0 * (n_db - 1 - d) / max(n_db - 1, 1), alpha=0.85, zorder=2 + d)
            for m, r in enumerate(line):
                ax.plot([r.false_alarms_per_day] * 2, [r.p25, r.p75], "-", color=colour(d),
                        lw=0.8, alpha=0.7)
                ax.plot(r.false_alarms_per_day, r.median_delay_s, MARKERS[m % len(MARKERS)],
                        color=colour(d), ms=7, mec="black", mew=0.4, zorder=3 + d)
                if d == n_db - 1:
                    ax.annotate(f"{r.on_delay_s:g} s", (r.false_alarms_per_day,
                                                        r.median_delay_s),
                                xytext=(9, -3), textcoords="offset points", fontsize=7)
                if r.missed_fraction > 0:
                    ax.annotate(f"{r.missed_fraction:.0%} missed",
                                (r.false_alarms_per_day, r.median_delay_s), fontsize=7,
                                xytext=(7, -11), textcoords="offset points", color="red")
        default = DEFAULT_RULES[case.rule]
        best = study.recommend(case.rule)
        for setting, (edge, size) in (
                ((default.on_delay_s, default.deadband), ("black", 13)),
                ((best.on_delay_s, best.deadband) if best else None, ("red", 17))):
            ring = study.row(case.rule, *setting) if setting else None
            if ring is not None:
                ax.plot(ring.false_alarms_per_day, ring.median_delay_s, "o", mfc="none",
                        mec=edge, ms=size, mew=1.4, ls="", zorder=20)
        ax.set_xscale("symlog", linthresh=linthresh, linscale=0.6)
        ax.set_xlim(-0.3 * linthresh, top * 2.0)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_title(f"{case.rule}\n({case.fault} from a wandering baseline; default "
                     f"{default.on_delay_s:g} s / {default.deadband:g})", fontsize=9)
        ax.set_xlabel("false alarms per feeder-day (symlog; 0 = none seen)")
        if j == 0:
            ax.set_ylabel("detection delay after the fault's onset [s]")
    handles = [Line2D([], [], color=colour(d), lw=2, label=f"deadband {db:g}")
               for d, db in enumerate(cfg.deadbands)]
    handles += [Line2D([], [], ls="", marker=MARKERS[m % len(MARKERS)], color="grey",
                       mec="black", label=f"on-delay {on:g} s")
                for m, on in enumerate(cfg.on_delays_s)]
    handles += [Line2D([], [], ls="", marker="o", mfc="none", mec="black", ms=11, mew=1.4,
                       label="rule default"),
                Line2D([], [], ls="", marker="o", mfc="none", mec="red", ms=13, mew=1.4,
                       label="recommended")]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 12), fontsize=8,
               frameon=False)
    fig.suptitle(f"Alarm tuning on the material-wander baseline: detection delay (median, "
                 f"whiskers: interquartile range over {cfg.seeds} seeds) against false alarms "
                 "per feeder-day; an alarm before the fault's onset is a false alarm",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    fig.savefig(path, dpi=100)
    plt.close(fig)
