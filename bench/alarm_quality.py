"""Alarm quality against issue 14's targets, on feeders whose material wanders as real
feedstock does, through the service's own evaluator (and, for one seed, its real engine).

Each seed is a feeder (:mod:`bench.tuning.runs`): 24 h of the simulator's ``material_wander``
at 1 Hz, calibrating itself on its first 30 minutes and learning its band in event time, with
the rules at their defaults; faults start from that wandering baseline after the band has
learned. Targets:

- ≤ 1 false alarm per simulated day per feeder on the healthy days, counting every rule but the
  wall-clock staleness ones (an alarm raised before a fault's onset is one of these);
- a densifying plug warned (any seizure alarm) ≥ 10 min before the true torque reaches 95 % of
  rated (``densification_slow``: × 25 over 30 min; the shipped 8-minute
  ``densification_seizure`` cannot be warned 10 min ahead, since it reaches 95 % 7.6 min after
  it begins: it is reported against the longest possible lead);
- a blown plug raised as critical ≤ 5 s after it blows;
- a starved feed raised (any blowback alarm) ≤ 2 min after the true torque has sagged 25 %.

Every fault of seed 0 is also posted, with the whole day before it, through the real ingest
pipeline and alarm engine (SQLite, batches of 5,000): each journal must hold the same
transitions, at the same event times, as the evaluator gave here.

Writes ``alarm_quality.md``, ``alarm_quality.csv`` and ``alarm_quality.png`` to ``--out``
(default ``docs/benchmarks``)::

    python bench/alarm_quality.py [--quick] [--out DIR] [--seeds N] [--jobs N]
    plugwatch bench alarm-quality [--quick] [--out DIR]

Default: 30 seeds, about 2 minutes on 2 cores; ``--quick``: 3 seeds of 10 h (a smoke test).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/alarm_quality.py``
    sys.path.insert(0, str(REPO_ROOT))

import matplotlib  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from sqlalchemy import select  # noqa: E402
from sqlalchemy.orm import Session  # noqa: E402

from adapters.simulator import PlantConfig, on_wandering_baseline  # noqa: E402
from bench.tuning.report import machine_lines  # noqa: E402
from bench.tuning.runs import (  # noqa: E402
    BASELINE,
    CALIBRATE_S,
    CHANNELS,
    DAY_S,
    FAULTS,
    T0,
    T0_US,
    FaultRun,
    SeedRun,
    readings,
    seed_task,
)
from bench.tuning.study import Config, Study, poisson_upper  # noqa: E402
from core.reading import Reading  # noqa: E402
from service.alarms.band import LEARN_TIME_S  # noqa: E402
from service.alarms.rules import RULESET  # noqa: E402
from service.db import upgrade  # noqa: E402
from service.demo import DEMO_FEEDER, DEMO_MAX_PLUG_PRESSURE_PA, demo_geometry_in  # noqa: E402
from service.feeders import create_feeder, create_feedstock  # noqa: E402
from service.runtime import build_runtime  # noqa: E402
from service.schemas import DriveIn, FeederCreate, FeedstockCreate  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.tables import JournalRow  # noqa: E402

matplotlib.use("Agg")

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
STEM = "alarm_quality"
TARGET_FA_PER_DAY = 1.0
TARGET_LEAD_S = 600.0
TARGET_CRITICAL_S = 5.0
TARGET_STARVED_S = 120.0
RATED_NM = PlantConfig().rated_screw_torque_nm
SEIZURE = tuple(r.name for r in RULESET.rules.values() if r.hazard == "seizure")
BLOWBACK = tuple(r.name for r in RULESET.rules.values() if r.hazard == "blowback")
CRITICAL = tuple(n for n, c in RULESET.defaults.items() if c.priority == "critical")
COUNTED = tuple(r.name for r in RULESET.rules.values() if r.clock == "event")
"""Every rule but the wall-clock ones"""
BATCH = 5000


@dataclass(frozen=True)
class Measure:
    """One fault of one seed against its target (times in s)."""

    seed: int
    fault: str
    onset_h: float
    value_s: float
    """Lead (densification) or delay (the others); NaN: never raised"""
    possible_s: float
    """Densification: the longest lead there could be (95 % reached − onset)"""

    def meets(self) -> bool:
        if math.isnan(self.value_s):
            return False
        if self.fault.startswith("densification"):
            return self.value_s >= TARGET_LEAD_S
        return self.value_s <= (TARGET_CRITICAL_S if self.fault == "blown_plug"
                                else TARGET_STARVED_S)


def first_after(fault: FaultRun, rules: Sequence[str], at_us: float) -> int | None:
    times = [t for rule, t, active in fault.transitions if active and rule in rules
             and t >= at_us]
    return min(times) if times else None


def measure(seed: int, fault: FaultRun) -> Measure:
    t = np.asarray(fault.t_us, dtype=np.float64)
    true = fault.true_torque_nm
    onset_h = (fault.onset_us - T0_US) / 3.6e9
    if fault.fault.startswith("densification"):
        t95 = float(t[np.argmax(true >= 0.95 * RATED_NM)])
        warned = first_after(fault, SEIZURE, fault.onset_us)
        return Measure(seed, fault.fault, onset_h,
                       math.nan if warned is None else (t95 - warned) / 1e6,
                       (t95 - fault.onset_us) / 1e6)
    if fault.fault == "blown_plug":
        scenario = FAULTS["blown_plug"].scenario
        first_s = min(e.at_s for e in scenario.events)
        blow_s = next(e.at_s for e in scenario.events
                      if e.kind == "densification" and e.params.get("over_s", 1) < 1)
        blow_us = fault.onset_us + (blow_s - first_s) * 1e6
        critical = first_after(fault, CRITICAL, blow_us)
        return Measure(seed, fault.fault, onset_h,
                       math.nan if critical is None else (critical - blow_us) / 1e6, math.nan)
    t25 = float(t[np.argmax(true <= 0.75 * true[0])])
    raised = first_after(fault, BLOWBACK, fault.onset_us)
    return Measure(seed, fault.fault, onset_h,
                   math.nan if raised is None else (raised - t25) / 1e6, math.nan)


@dataclass(frozen=True)
class EngineCheck:
    readings: int
    transitions: int
    equal: bool
    readings_per_s: float
    """Through the whole pipeline (validate, store, alarms), SQLite, batches of 5,000"""


def engine_checks(run: SeedRun) -> EngineCheck:
    """Every fault of the seed, the day before it included, through the real engine."""
    checks = [engine_check(run, fault) for fault in run.faults]
    seconds = sum(c.readings / c.readings_per_s for c in checks)
    return EngineCheck(sum(c.readings for c in checks), sum(c.transitions for c in checks),
                       all(c.equal for c in checks), sum(c.readings for c in checks) / seconds)


def engine_check(run: SeedRun, fault: FaultRun) -> EngineCheck:
    """One fault of the seed, the day before it included, through the real engine."""
    case = FAULTS[fault.fault]
    at_s = (fault.onset_us - T0_US) / 1e6
    columns = readings(run.seed, on_wandering_baseline(case.scenario, at_s, BASELINE),
                       at_s + case.after_s)
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/quality.db"
        upgrade(url)
        runtime = build_runtime(Settings(database_url=url, data_dir=Path(tmp)))
        with runtime.sessions() as session:
            config = PlantConfig()
            fs = config.feedstock
            feedstock = create_feedstock(session, FeedstockCreate(
                name=fs.name, wall_friction_angle_deg=fs.wall_friction_angle_deg,
                internal_friction_angle_deg=fs.internal_friction_angle_deg))
            feeder = create_feeder(session, FeederCreate(
                name=DEMO_FEEDER, geometry=demo_geometry_in(),
                drive=DriveIn(motor_rated_torque_nm=95.0, gear_ratio=25.0,
                              drive_efficiency=0.92, rated_screw_speed_rad_s=6.0),
                feedstock_id=feedstock.id, max_plug_pressure_pa=DEMO_MAX_PLUG_PRESSURE_PA,
                bands={"auto_calibrate_s": CALIBRATE_S}))
            session.commit()
            feeder_id = feeder.id
        batch: list[Reading] = []
        began, posted = time.perf_counter(), 0
        for i, ts in enumerate(columns.t_us):
            moment = T0 + timedelta(microseconds=ts - T0_US)
            batch += [Reading(feeder_id, moment, c, columns.values[c][i], "simulator")
                      for c in CHANNELS]
            if len(batch) >= BATCH or i == len(columns.t_us) - 1:
                runtime.pipeline.ingest(batch)
                posted += len(batch)
                batch = []
        seconds = time.perf_counter() - began
        with Session(runtime.engine) as session:
            journal = {(j.rule, j.event_us, j.event == "activated") for j in session.scalars(
                select(JournalRow).where(JournalRow.event.in_(
                    ("activated", "returned_to_normal", "cleared"))))}
        runtime.close()
    pure = {t for t in run.healthy if t[1] < fault.onset_us} | set(fault.transitions)
    return EngineCheck(posted, len(pure), journal == pure, posted / seconds)


# ----------------------------------------------------------------------------- the report


@dataclass(frozen=True)
class Result:
    runs: list[SeedRun]
    measures: list[Measure]
    check: EngineCheck
    days: float
    seconds: float

    def false_alarms(self) -> Counter[str]:
        return Counter(rule for run in self.runs for rule, _, active in run.healthy
                       if active and rule in COUNTED)

    def of(self, fault: str) -> list[Measure]:
        return [m for m in self.measures if m.fault == fault]


def describe(values: Sequence[float], worst: str) -> str:
    got = [v for v in values if not math.isnan(v)]
    if not got:
        return "never raised"
    missed = len(values) - len(got)
    edge = min(got) if worst == "min" else max(got)
    text = f"{worst} {edge:.0f} s, median {statistics.median(got):.0f} s"
    return text + (f", {missed} never raised" if missed else "")


def target_rows(result: Result) -> list[tuple[str, str, str, bool]]:
    alarms = sum(result.false_alarms().values())
    per_day = alarms / result.days
    rows = [("false alarms per feeder-day, healthy wandering days (every rule but "
             "staleness)", f"≤ {TARGET_FA_PER_DAY:g}",
             f"{per_day:.2f} ({alarms} in {result.days:.0f} feeder-days; 95 % upper bound "
             f"{poisson_upper(alarms) / result.days:.2f})", per_day <= TARGET_FA_PER_DAY)]
    specs = (("densification_slow", "densifying plug (× 25 over 30 min): warned before torque "
              "reaches 95 % of rated", f"≥ {TARGET_LEAD_S / 60:g} min", "min"),
             ("blown_plug", "blown plug: critical after it blows", f"≤ {TARGET_CRITICAL_S:g} s",
              "max"),
             ("starved_feed", "starved feed: raised after torque sagged 25 %",
              f"≤ {TARGET_STARVED_S / 60:g} min", "max"))
    for fault, what, target, worst in specs:
        mine = result.of(fault)
        rows.append((what, target, describe([m.value_s for m in mine], worst)
                     + f" ({sum(m.meets() for m in mine)} of {len(mine)} seeds meet it)",
                     bool(mine) and all(m.meets() for m in mine)))
    return rows


def write_csv(result: Result, path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["seed", "fault", "onset_h", "value_s", "longest_possible_s",
                         "meets_target", "k_over_hidden_k", "band_lower", "band_upper",
                         "false_alarms_that_day"])
        for m in result.measures:
            run = next(r for r in result.runs if r.seed == m.seed)
            band = run.band or (math.nan, math.nan, "")
            writer.writerow([m.seed, m.fault, f"{m.onset_h:.2f}", f"{m.value_s:.1f}",
                             f"{m.possible_s:.1f}", m.meets(), f"{run.k_over_hidden:.4f}",
                             f"{band[0]:.3f}", f"{band[1]:.3f}",
                             sum(1 for _, _, a in run.healthy if a)])


def plot(result: Result, path: Path) -> None:
    fig, axes = plt.subplots(2, 1, figsize=(12, 8.5), gridspec_kw={"height_ratios": [3, 2]})
    trace = next(r for r in result.runs if r.seed == 0).trace
    hours = [(t - T0_US) / 3.6e9 for t, *_ in trace]
    ax = axes[0]
    ax.plot(hours, [p[1] for p in trace], lw=0.8, color="black",
            label="measured / expected torque, 1-min mean")
    for index, label, colour in ((2, "band bottom", "tab:blue"), (3, "band top", "tab:red")):
        ax.plot(hours, [math.nan if p[index] is None else p[index] for p in trace],
                color=colour, lw=1.6, label=label)
    learned = [h for h, p in zip(hours, trace, strict=True) if p[4] == "learned"]
    if learned:
        ax.axvspan(0, learned[0], color="grey", alpha=0.12,
                   label="calibrating, then provisional")
    ax.set_xlabel("hours (seed 0's healthy day)")
    ax.set_ylabel("ratio to k × model [-]")
    ax.set_title("How to read the band: the feeder's own healthy variability, learned; the "
                 "model rules alarm outside it", fontsize=10)
    ax.legend(fontsize=8, loc="upper right", ncol=4)
    ax.grid(alpha=0.3)
    ax = axes[1]
    groups = [("densification_slow", "densification\n30 min: lead [min]", 1 / 60,
               TARGET_LEAD_S / 60),
              ("densification_seizure", "densification\n8 min: lead [min]", 1 / 60, None),
              ("blown_plug", "blown plug:\ncritical after [s]", 1.0, TARGET_CRITICAL_S),
              ("starved_feed", "starved feed: after\n25 % sag [s]", 1.0, TARGET_STARVED_S)]
    for i, (fault, _, scale, target) in enumerate(groups):
        values = [m.value_s * scale for m in result.of(fault) if not math.isnan(m.value_s)]
        jitter = np.linspace(-0.15, 0.15, max(len(values), 1))[:len(values)]
        ax.plot(i + jitter, values, "o", ms=4, alpha=0.75)
        if target is not None:
            ax.plot([i - 0.3, i + 0.3], [target, target], "r--", lw=1.2)
    ax.set_xticks(range(len(groups)), [g[1] for g in groups], fontsize=8)
    ax.set_ylabel("per seed (red dashes: target)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def markdown(result: Result, command: str, jobs: int) -> str:
    alarms = result.false_alarms()
    bands = [r.band for r in result.runs if r.band]
    k_ratios = [r.k_over_hidden for r in result.runs]
    fast = result.of("densification_seizure")
    study = Study(Config(False, len(result.runs), DAY_S, (), (), 0, jobs), [], {},
                  result.seconds)
    rows = target_rows(result)
    check = result.check
    lines = [
        "# Alarm quality on wandering material (issue 14's targets)", "",
        "Generated by `bench/alarm_quality.py`; numbers are from one run on the machine below.",
        "", *machine_lines(study, command), "",
        f"![alarm quality]({STEM}.png)", "",
        "## Targets", "",
        "| target | required | measured | met |", "| --- | --- | --- | --- |",
        *[f"| {what} | {target} | {measured} | {'yes' if ok else '**no**'} |"
          for what, target, measured, ok in rows], "",
        f"Informative: the shipped `densification_seizure` (× 25 over 8 min) reaches 95 % of "
        f"rated {describe([m.possible_s for m in fast], 'min')} after it begins, so no alarm "
        f"can warn it 10 min ahead; it was warned {describe([m.value_s for m in fast], 'min')}"
        f" before (of {len(fast)} seeds).", "",
        "## The healthy days", "",
        "- False alarms by rule: " + (", ".join(f"`{r}` {n}" for r, n in alarms.items())
                                       or "none") + ".",
        f"- The calibration from the first {CALIBRATE_S / 60:g} min sat wherever the material "
        f"happened to be: k / hidden k from {min(k_ratios):.3f} to {max(k_ratios):.3f}; the "
        f"learned band does not depend on it (the provisional band, the first "
        f"{LEARN_TIME_S / 3600:g} h, is centred on what has been learned once 30 min are).",
        f"- The band at the end of the day, relative to k: bottom "
        f"{min(b[0] for b in bands):.2f}–{max(b[0] for b in bands):.2f}, top "
        f"{min(b[1] for b in bands):.2f}–{max(b[1] for b in bands):.2f} ("
        + ", ".join(f"{n} {mode}" for mode, n in Counter(b[2] for b in bands).items())
        + ").", "",
        "## The engine agrees", "",
        f"Each of seed 0's {len(FAULTS)} faults with the day before it, {check.readings:,} "
        f"readings in all, posted through the real ingest pipeline and alarm engine (SQLite, "
        f"batches of {BATCH:,}, {check.readings_per_s:,.0f} readings/s with alarms): the "
        f"journals hold {'the same' if check.equal else '**different**'} "
        f"{check.transitions} transitions (rule, event time, active) as the evaluator gave "
        "here.", "",
        "## Method", "",
        f"- {len(result.runs)} seeds (0–{len(result.runs) - 1}), each a feeder of the demo "
        f"plant at 1 Hz (`bench/tuning/runs.py`); {result.days:.0f} healthy feeder-days of "
        "`material_wander` (φ_i: Ornstein-Uhlenbeck, spread 1°, 10 min; reactor pressure: 3 %, "
        "20 min; see docs/simulator.md), rules at their defaults, readings fed as live "
        "traffic in event time.",
        "- Faults (`bench.tuning.runs.FAULTS`) start from the wandering baseline at onsets "
        "spread between 8 h and 22 h; the evaluator is forked from the healthy day at the "
        "onset (the readings before it are the same, which is checked), so an alarm before "
        "the onset counts once, as a false alarm, never as a detection.",
        "- Densification: lead = the moment the true (noise-free) torque reaches 95 % of rated "
        "minus the first seizure alarm (any of " + ", ".join(f"`{r}`" for r in SEIZURE)
        + ") at or after the onset. Blown plug: delay = first critical alarm ("
        + ", ".join(f"`{r}`" for r in CRITICAL) + ") minus the moment it blows. Starved "
        "feed: delay = first blowback alarm (" + ", ".join(f"`{r}`" for r in BLOWBACK)
        + ") minus the moment the true torque is 25 % below its value at the onset (negative: "
        "raised before).",
        "- Per-seed rows: [`alarm_quality.csv`](alarm_quality.csv).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="3 seeds of 10 h (a smoke test)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"output directory (default: {DEFAULT_OUT})")
    parser.add_argument("--seeds", type=int, default=None, help="seeds (feeders); ≥ 20")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="worker processes (default: os.cpu_count())")
    args = parser.parse_args(argv)
    seeds = args.seeds or (3 if args.quick else 30)
    day_s = 10 * 3600.0 if args.quick else DAY_S
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    began = time.perf_counter()
    tasks = [(seed, day_s) for seed in range(seeds)]
    if args.jobs <= 1:
        runs = [seed_task(t) for t in tasks]
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            runs = list(pool.map(seed_task, tasks))
    measures = [measure(run.seed, fault) for run in runs for fault in run.faults]
    check = engine_checks(runs[0])
    result = Result(runs, measures, check, seeds * day_s / DAY_S, time.perf_counter() - began)
    command = "plugwatch bench alarm-quality" + (" --quick" if args.quick else "")
    write_csv(result, out / f"{STEM}.csv")
    plot(result, out / f"{STEM}.png")
    (out / f"{STEM}.md").write_text(markdown(result, command, args.jobs), encoding="utf-8")
    for what, target, measured, ok in target_rows(result):
        print(f"{'met' if ok else 'NOT MET'}: {what} {target}: {measured}")
    print(f"engine check: {'equal' if check.equal else 'DIFFERENT'} ({check.transitions} "
          f"transitions); wrote {STEM}.md, .csv, .png to {out} in {result.seconds:.0f} s",
          file=sys.stderr)
    return 0 if check.equal else 1


if __name__ == "__main__":
    raise SystemExit(main())
