"""Speed against accuracy for every way of computing the model result.

Three scene families (straight plug = the demo feeder; a converging plug; a variable-pitch screw
with the converging plug), each with a mild and a harsh feedstock, are evaluated by the model's
closed form, the thesis' rectangle sums, the trapezoid rule, Gauss–Legendre rules, scipy's ODE
solvers and the batch evaluator. Each result's peak pressure and total torque are compared with
:func:`model.reference.reference_evaluate` (mpmath, 30 digits), computed once per scene.

Writes ``model_speed_accuracy.csv``, ``model_speed_accuracy.png`` and ``model_bench.md`` to
``--out`` (default ``docs/benchmarks``) and prints the table. ``--quick`` runs a reduced set in
well under 30 s (smoke test)::

    python bench/model_bench.py [--quick] [--out DIR]
    python -m bench.model_bench [--quick] [--out DIR]

Rows aggregate a family's feedstocks: the time is the median over its scenes of each scene's
median time per evaluation, the errors are the worst over its scenes.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import functools
import gc
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/model_bench.py``
    sys.path.insert(0, str(REPO_ROOT))

import numpy as np  # noqa: E402
import scipy  # noqa: E402

from bench.methods import (  # noqa: E402
    Estimate,
    closed_form,
    gauss_legendre,
    ode,
    rectangle,
    trapezoid,
)
from model import (  # noqa: E402
    Feedstock,
    Geometry,
    ModelError,
    Scene,
    compile_geometry,
    demo_feedstock,
    demo_geometry,
    evaluate,
    evaluate_batch,
)
from model.reference import ReferenceResult, reference_evaluate  # noqa: E402

DEFAULT_OUT = REPO_ROOT / "docs" / "benchmarks"
CSV_NAME = "model_speed_accuracy.csv"
PNG_NAME = "model_speed_accuracy.png"
MD_NAME = "model_bench.md"
TARGET_ERROR = 1e-9
"""Relative error the default method must reach [-]"""
TARGET_SECONDS_PER_SCENE = 40e-6
"""Time per scene the default method must beat, median per family (issue 11) [s]"""
TARGET_BATCH_SCENES_PER_S = 200_000.0
"""Batch throughput target [scenes/s]"""
ERROR_FLOOR = 1e-16
"""Errors below this are plotted at :data:`ERROR_PLOT_VALUE`"""
ERROR_PLOT_VALUE = 1e-17
SAMPLE_TARGET_S = 2e-3
"""Aim for timing samples of at least this length (calls are repeated inside one) [s]"""
BACKPRESSURE_PA = 273_000.0
"""Backpressure of every family scene (Table 7.3's mean) [Pa]"""
REFERENCE_DIGITS = 30


# ---------------------------------------------------------------------------------- scenes


@dataclass(frozen=True)
class Family:
    """One scene family: a geometry with a few feedstocks."""

    key: str
    """Short name used in the CSV"""
    label: str
    """Human-readable description"""
    geometry: Geometry
    feedstocks: tuple[Feedstock, ...]

    @property
    def scenes(self) -> tuple[Scene, ...]:
        return tuple(Scene(self.geometry, fs, BACKPRESSURE_PA) for fs in self.feedstocks)


def converging_geometry(pitch_m: float | tuple[float, ...] = 2.0 * 0.0254) -> Geometry:
    """The demo feeder's converging variant: R_c 0.030 → 0.0245 m over the first 40 mm of plug,
    after a throat converging 0.0381 → 0.030 m over the last 80 mm of flights."""
    return demo_geometry(pitch_m, variant="converging")


VARIABLE_PITCH_M = (0.06, 0.06, 0.05, 0.04, 0.04, 0.04)
"""Pitch per node of the variable-pitch family (the plug's values are unused) [m]"""


def families(quick: bool) -> tuple[Family, ...]:
    """The three scene families; ``quick`` keeps only the mild feedstock."""
    mild = demo_feedstock()
    harsh = Feedstock(wall_friction_angle_deg=25.0, internal_friction_angle_deg=40.0,
                      name="harsh (φ_w 25°, φ_i 40°)")
    feeds = (mild,) if quick else (mild, harsh)
    return (
        Family("straight", "straight plug (demo feeder)", demo_geometry(), feeds),
        Family("converging", "converging plug (R_c 30 → 24.5 mm over 40 mm)",
               converging_geometry(), feeds),
        Family("variable_pitch", "variable pitch 60 → 40 mm + converging plug",
               converging_geometry(VARIABLE_PITCH_M), feeds),
    )


def feedstock_label(fs: Feedstock) -> str:
    return f"φ_w {fs.wall_friction_angle_deg:.1f}° / φ_i {fs.internal_friction_angle_deg:.0f}°"


# --------------------------------------------------------------------------------- methods


@dataclass(frozen=True)
class Case:
    """One method at one setting."""

    method: str
    setting: str
    run: Callable[[Scene], Estimate]


def closed_form_cold(scene: Scene) -> Estimate:
    """The default with the geometry cache emptied first (a geometry seen for the first time)."""
    compile_geometry.cache_clear()
    return closed_form(scene)


def cases(quick: bool) -> list[Case]:
    """Every (method, setting) to run."""
    steps_m = (1e-2, 1e-3) if quick else (1e-2, 3e-3, 1e-3, 3e-4, 1e-4)
    counts = (16, 256) if quick else (4, 16, 64, 256, 1024, 4096)
    orders = (4, 16) if quick else (2, 4, 8, 16)
    rtols = (1e-3, 1e-9) if quick else (1e-3, 1e-6, 1e-9, 1e-12)
    solvers = ("DOP853",) if quick else ("RK45", "DOP853", "LSODA")
    found = [Case("closed_form", "cached geometry", closed_form),
             Case("closed_form", "cold cache", closed_form_cold)]
    found += [Case("rectangle", f"dz={s:.0e} m", functools.partial(rectangle, step_m=s))
              for s in steps_m]
    found += [Case("trapezoid", f"n={n}/piece", functools.partial(trapezoid, steps=n))
              for n in counts]
    found += [Case("gauss_legendre", f"n={n}/piece", functools.partial(gauss_legendre, order=n))
              for n in orders]
    found += [Case(f"ode_{m}", f"rtol={r:.0e}", functools.partial(ode, solver=m, rtol=r))
              for m in solvers for r in rtols]
    return found


# ---------------------------------------------------------------------------------- timing


@dataclass(frozen=True)
class Config:
    quick: bool
    budget_s: float
    """Timing budget per (case, scene) [s]"""
    min_samples: int
    batch_size: int
    out_dir: Path
    load_average: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    """os.getloadavg() when the run started"""


def seconds_per_call(fn: Callable[[], object], budget_s: float, min_samples: int) -> float:
    """Median time of one call [s]: samples of ≥ SAMPLE_TARGET_S, GC off, for ``budget_s``."""
    start = time.perf_counter()
    fn()
    number = max(1, int(SAMPLE_TARGET_S / max(time.perf_counter() - start, 1e-9)))
    samples: list[float] = []
    gc_enabled = gc.isenabled()
    gc.disable()
    try:
        deadline = time.perf_counter() + budget_s
        while len(samples) < min_samples or time.perf_counter() < deadline:
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            samples.append((time.perf_counter() - t0) / number)
    finally:
        if gc_enabled:
            gc.enable()
    return statistics.median(samples)


def rel_err(value: float, reference: float) -> float:
    """|value / reference − 1|, NaN for a failed value [-]."""
    return abs(value / reference - 1.0) if math.isfinite(value) else math.nan


# ----------------------------------------------------------------------------- measurement


@dataclass(frozen=True)
class Row:
    """One CSV row; a family's scenes aggregated (median time, worst errors)."""

    family: str
    method: str
    setting: str
    seconds_per_eval: float
    rel_err_peak: float
    rel_err_torque: float

    @property
    def worst_err(self) -> float:
        return max(self.rel_err_peak, self.rel_err_torque)


def measure(case: Case, scene: Scene, ref: ReferenceResult, cfg: Config) -> Row:
    """Time one case on one scene and compare with the reference (NaN when the method fails)."""
    try:
        est = case.run(scene)
    except ModelError:
        return Row("", case.method, case.setting, math.nan, math.nan, math.nan)
    seconds = seconds_per_call(functools.partial(case.run, scene), cfg.budget_s, cfg.min_samples)
    return Row("", case.method, case.setting, seconds,
               rel_err(est.peak_pressure_pa, ref.peak_pressure_pa),
               rel_err(est.total_torque_nm, ref.total_torque_nm))


def aggregate(family: str, rows: Sequence[Row]) -> Row:
    """Median time and worst errors over a family's scenes (NaN if any scene failed)."""
    def worst(values: list[float]) -> float:
        return math.nan if any(math.isnan(v) for v in values) else max(values)

    return Row(family, rows[0].method, rows[0].setting,
               statistics.median(r.seconds_per_eval for r in rows),
               worst([r.rel_err_peak for r in rows]), worst([r.rel_err_torque for r in rows]))


@dataclass(frozen=True)
class BatchFigure:
    family: str
    scenes: int
    seconds: float
    """Median time of one batch call [s]"""

    @property
    def scenes_per_s(self) -> float:
        return self.scenes / self.seconds


def batch_inputs(n: int, seed: int = 20240601) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random backpressure [Pa], φ_w [deg], φ_i [deg] for n scenes."""
    rng = np.random.default_rng(seed)
    return (rng.uniform(50e3, 500e3, n), rng.uniform(15.0, 30.0, n), rng.uniform(35.0, 60.0, n))


def measure_batch(family: Family, refs: Sequence[ReferenceResult],
                  cfg: Config) -> tuple[Row, BatchFigure]:
    """Batch throughput on random scenes over the family's geometry, and its error on the family's
    own scenes."""
    sigma, wall, internal = batch_inputs(cfg.batch_size)
    seconds = seconds_per_call(
        functools.partial(evaluate_batch, family.geometry, sigma, wall, internal),
        cfg.budget_s * 4, cfg.min_samples + 4)
    own = evaluate_batch(family.geometry, [BACKPRESSURE_PA] * len(refs),
                         [f.wall_friction_angle_deg for f in family.feedstocks],
                         [f.internal_friction_angle_deg for f in family.feedstocks])
    row = Row(family.key, "batch", f"N={cfg.batch_size}", seconds / cfg.batch_size,
              max(rel_err(float(p), r.peak_pressure_pa)
                  for p, r in zip(own.peak_pressure_pa, refs, strict=True)),
              max(rel_err(float(t), r.total_torque_nm)
                  for t, r in zip(own.total_torque_nm, refs, strict=True)))
    return row, BatchFigure(family.key, cfg.batch_size, seconds)


@dataclass
class Results:
    rows: list[Row]
    batches: list[BatchFigure]
    closed_form_scene_s: list[float]
    """The default's median time on every scene [s]"""
    scene_notes: list[str]
    """One markdown table line per scene (its reference values and warnings)"""
    off_end_peaks: list[str]
    """Scenes whose pressure peaks away from the flight end"""


def references(family: Family) -> list[ReferenceResult]:
    refs = []
    for scene in family.scenes:
        start = time.perf_counter()
        refs.append(reference_evaluate(scene, digits=REFERENCE_DIGITS))
        print(f"  reference {family.key} / {feedstock_label(scene.feedstock)}: "
              f"{time.perf_counter() - start:.1f} s", file=sys.stderr)
    return refs


def scene_note(family: Family, scene: Scene, ref: ReferenceResult) -> tuple[str, str]:
    """A markdown table line for the scene, and a note if its peak is not at the flight end."""
    result = evaluate(scene)
    codes = ", ".join(result.warning_codes) or "—"
    line = (f"| {family.key} | {feedstock_label(scene.feedstock)} | {ref.peak_pressure_pa:.6g} "
            f"| {result.peak_x_m:.3g} | {ref.flight_end_pressure_pa:.6g} "
            f"| {ref.total_torque_nm:.6g} | {codes} |")
    if "PEAK_NOT_AT_FLIGHT_END" not in result.warning_codes:
        return line, ""
    where = ("a profile node" if any(math.isclose(result.peak_x_m, x, abs_tol=1e-12)
                                     for x in family.geometry.breakpoints_m) else "inside a piece")
    return line, (f"{family.key} / {feedstock_label(scene.feedstock)} (x = "
                  f"{result.peak_x_m:.3g} m, {where})")


def run_family(family: Family, all_cases: Sequence[Case], cfg: Config, results: Results) -> None:
    refs = references(family)
    for scene, ref in zip(family.scenes, refs, strict=True):
        line, peak_note = scene_note(family, scene, ref)
        results.scene_notes.append(line)
        if peak_note:
            results.off_end_peaks.append(peak_note)
    for case in all_cases:
        per_scene = [measure(case, s, r, cfg) for s, r in zip(family.scenes, refs, strict=True)]
        if case.method == "closed_form" and case.setting == "cached geometry":
            results.closed_form_scene_s += [r.seconds_per_eval for r in per_scene]
        results.rows.append(aggregate(family.key, per_scene))
    row, figure = measure_batch(family, refs, cfg)
    results.rows.append(row)
    results.batches.append(figure)


def run(cfg: Config) -> Results:
    results = Results([], [], [], [], [])
    all_cases = cases(cfg.quick)
    for family in families(cfg.quick):
        print(f"family {family.key} ...", file=sys.stderr)
        run_family(family, all_cases, cfg, results)
    return results


# ------------------------------------------------------------------------------- reporting


def fmt_err(value: float) -> str:
    return "failed" if math.isnan(value) else f"{value:.1e}"


def fmt_time(seconds: float) -> str:
    if math.isnan(seconds):
        return "—"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.2f} µs" if seconds < 1e-5 else f"{seconds * 1e6:.0f} µs"
    return f"{seconds * 1e3:.2f} ms"


def print_table(rows: Sequence[Row]) -> None:
    head = f"{'family':<15} {'method':<15} {'setting':<16} {'time/eval':>10} " \
           f"{'err peak':>9} {'err torque':>10}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r.family:<15} {r.method:<15} {r.setting:<16} {fmt_time(r.seconds_per_eval):>10} "
              f"{fmt_err(r.rel_err_peak):>9} {fmt_err(r.rel_err_torque):>10}")


def write_csv(rows: Sequence[Row], path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["family", "method", "setting", "seconds_per_eval", "rel_err_peak",
                         "rel_err_torque"])
        for r in rows:
            writer.writerow([r.family, r.method, r.setting, f"{r.seconds_per_eval:.6e}",
                             f"{r.rel_err_peak:.6e}", f"{r.rel_err_torque:.6e}"])


def plot_value(err: float) -> float:
    return ERROR_PLOT_VALUE if err < ERROR_FLOOR else err


def series_name(row: Row) -> str:
    """Plot series: one per method, the default's cold-cache setting apart."""
    return "closed_form (cold cache)" if row.setting == "cold cache" else row.method


def plot(rows: Sequence[Row], family_list: Sequence[Family], path: Path) -> None:
    """Log–log time against torque error, one panel per family, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(series_name(r) for r in rows))
    colours = plt.get_cmap("tab10")
    markers = "**osD^v<>ph"
    fig, axes = plt.subplots(1, len(family_list), figsize=(6.0 * len(family_list), 5.6),
                             sharey=True, squeeze=False)
    for ax, family in zip(axes[0], family_list, strict=True):
        for i, name in enumerate(names):
            sel = [r for r in rows if r.family == family.key and series_name(r) == name
                   and not math.isnan(r.rel_err_torque)]
            single = name.startswith("closed_form") or name == "batch"
            ax.plot([r.seconds_per_eval for r in sel], [plot_value(r.rel_err_torque) for r in sel],
                    ls="none" if single else "-", marker=markers[i % len(markers)],
                    ms=13 if name.startswith("closed_form") else 6, color=colours(i % 10),
                    mfc="none" if "cold" in name else colours(i % 10), label=name)
        _decorate(ax, family)
    axes[0][0].set_ylabel("relative error of total torque vs mpmath reference")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(names), frameon=False)
    fig.suptitle("PlugWatch model: speed vs accuracy (each line runs coarse → fine setting; "
                 f"errors < 1e-16 drawn at 1e-17; dashed: {TARGET_ERROR:.0e} target, dotted: "
                 f"{TARGET_SECONDS_PER_SCENE * 1e6:.0f} µs)")
    fig.tight_layout(rect=(0.0, 0.06, 1.0, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _decorate(ax: object, family: Family) -> None:
    from matplotlib.axes import Axes

    assert isinstance(ax, Axes)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(3e-18, 3e-1)
    ax.axhline(TARGET_ERROR, color="grey", ls="--", lw=1)
    ax.axvline(TARGET_SECONDS_PER_SCENE, color="grey", ls=":", lw=1)
    ax.set_xlabel("time per evaluation [s]")
    ax.set_title(family.label, fontsize=10)
    ax.grid(True, which="major", alpha=0.3)


# -------------------------------------------------------------------------------- markdown


def select(rows: Sequence[Row], method: str, family: str | None = None,
           setting: str | None = None) -> list[Row]:
    return [r for r in rows if r.method == method and (family is None or r.family == family)
            and (setting is None or r.setting == setting)]


def cheapest_reaching(rows: Sequence[Row], target: float) -> Row | None:
    ok = [r for r in rows if not math.isnan(r.worst_err) and r.worst_err <= target]
    return min(ok, key=lambda r: r.seconds_per_eval) if ok else None


def most_accurate(rows: Sequence[Row]) -> Row | None:
    ok = [r for r in rows if not math.isnan(r.worst_err)]
    return min(ok, key=lambda r: r.worst_err) if ok else None


def other_methods(rows: Sequence[Row]) -> list[str]:
    return [m for m in dict.fromkeys(r.method for r in rows) if m not in ("closed_form", "batch")]


def machine_lines(cfg: Config) -> list[str]:
    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return [
        f"- Date: {now}; run: `python bench/model_bench.py{' --quick' if cfg.quick else ''}`",
        f"- Machine: {platform.platform()}, {platform.machine()}, "
        f"{platform.processor() or 'processor n/a'}, os.cpu_count() = {os.cpu_count()}; "
        f"load average at the start {cfg.load_average[0]:.2f} / {cfg.load_average[1]:.2f} / "
        f"{cfg.load_average[2]:.2f} (1 / 5 / 15 min: other processes share the cores)",
        f"- Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}",
        f"- Timing: `time.perf_counter`, GC off, median of repeated samples "
        f"(≥ {cfg.min_samples} samples, ~{cfg.budget_s:g} s per method × scene); "
        f"reference: `reference_evaluate(scene, digits={REFERENCE_DIGITS})` once per scene.",
    ]


@dataclass(frozen=True)
class Headline:
    """The figures the targets are judged on."""

    worst_err: float
    """Default's worst relative error, peak and torque, over all scenes [-]"""
    median_s: float
    """Default's median time over all scenes [s]"""
    family_s: dict[str, float]
    """Default's median time per family [s]"""
    cold_median_s: float
    batch_scenes_per_s: float
    """Batch throughput on the demo geometry [scenes/s]"""
    dop853_ratio: list[float]
    """DOP853 (rtol 1e-9) time / closed-form time, per family"""


def headline(res: Results) -> Headline:
    cf = select(res.rows, "closed_form", setting="cached geometry")
    cold = select(res.rows, "closed_form", setting="cold cache")
    straight = [b for b in res.batches if b.family == "straight"]
    ratios = []
    for r in cf:
        dop = select(res.rows, "ode_DOP853", r.family, "rtol=1e-09")
        if dop and not math.isnan(dop[0].seconds_per_eval):
            ratios.append(dop[0].seconds_per_eval / r.seconds_per_eval)
    return Headline(max(r.worst_err for r in cf), statistics.median(res.closed_form_scene_s),
                    {r.family: r.seconds_per_eval for r in cf},
                    statistics.median(r.seconds_per_eval for r in cold),
                    straight[0].scenes_per_s if straight else math.nan, ratios)


def _speed_verdict(h: Headline) -> str:
    per_family = ", ".join(f"{k} {v * 1e6:.0f} µs" for k, v in h.family_s.items())
    slow = [k for k, v in h.family_s.items() if v > TARGET_SECONDS_PER_SCENE]
    fast = [k for k in h.family_s if k not in slow]
    verdict = ("met on every family" if not slow else
               f"NOT met on {', '.join(slow)}" + (f", met on {', '.join(fast)}" if fast else ""))
    return (f"speed {verdict} (median per family: {per_family}; worst "
            f"{max(h.family_s.values()) / TARGET_SECONDS_PER_SCENE:.2f}× the budget)")


def target_lines(h: Headline) -> list[str]:
    err_ok = h.worst_err <= TARGET_ERROR
    batch_ok = h.batch_scenes_per_s >= TARGET_BATCH_SCENES_PER_S
    ratio = (f"In this run the closed form is {min(h.dop853_ratio):.0f}–{max(h.dop853_ratio):.0f}× "
             "faster than `ode` with DOP853 at rtol 1e-9 (per family), and the batch evaluator "
             f"is {h.batch_scenes_per_s * h.family_s.get('straight', h.median_s):.0f}× faster "
             "per scene than `evaluate` on the demo geometry."
             if h.dop853_ratio else "")
    return [
        f"**Targets:** the default (`evaluate`, closed form) within {TARGET_ERROR:.0e} of the "
        f"reference at ≤ {TARGET_SECONDS_PER_SCENE * 1e6:.0f} µs per scene — "
        f"accuracy {'met' if err_ok else 'NOT met'} (worst {h.worst_err:.1e}), "
        f"{_speed_verdict(h)}; batch ≥ {TARGET_BATCH_SCENES_PER_S:,.0f} scenes/s — "
        f"{'met' if batch_ok else 'NOT met'} ({h.batch_scenes_per_s:,.0f} scenes/s on the demo "
        f"geometry). {ratio}",
    ]


def summary_lines(res: Results, h: Headline, family_list: Sequence[Family]) -> list[str]:
    lines = ["| quantity | value |", "| --- | --- |",
             f"| default (closed form): worst relative error, peak and torque, all scenes "
             f"| {h.worst_err:.1e} |",
             f"| default: median time per scene (geometry compiled and cached) "
             f"| {fmt_time(h.median_s)} |",
             *(f"| default: median time per scene, {k} | {fmt_time(v)} |"
               for k, v in h.family_s.items()),
             f"| default, geometry cache cleared before every call | {fmt_time(h.cold_median_s)} |"]
    lines += [f"| batch, {b.family} geometry, N = {b.scenes:,} | {b.scenes_per_s:,.0f} scenes/s "
              f"({fmt_time(b.seconds)} per call) |" for b in res.batches]
    lines += ["", f"Cheapest setting reaching {TARGET_ERROR:.0e} on both peak pressure and torque "
              "(worst over the family's feedstocks), with its time per evaluation:", "",
              "| method | " + " | ".join(f.key for f in family_list) + " |",
              "| --- |" + " --- |" * len(family_list)]
    for method in other_methods(res.rows):
        cells = []
        for f in family_list:
            rows = select(res.rows, method, f.key)
            hit, best = cheapest_reaching(rows, TARGET_ERROR), most_accurate(rows)
            cells.append(f"{hit.setting} ({fmt_time(hit.seconds_per_eval)})" if hit
                         else f"never (best {best.worst_err:.0e} at {best.setting})" if best
                         else "failed")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines


def failure_lines(res: Results, family_list: Sequence[Family]) -> list[str]:
    lines = []
    for method in other_methods(res.rows):
        never = [f.key for f in family_list
                 if cheapest_reaching(select(res.rows, method, f.key), TARGET_ERROR) is None]
        if never:
            lines.append(f"- **{method}** never reaches {TARGET_ERROR:.0e} within the settings "
                         f"tried on: {', '.join(never)}.")
    lines += [_finest_line(res.rows, m, family_list) for m in ("rectangle", "trapezoid")]
    lines += [_gauss_line(res.rows, family_list)]
    lines += [_ode_line(res.rows, m) for m in other_methods(res.rows) if m.startswith("ode_")]
    if res.off_end_peaks:
        lines.append(
            f"- **The model itself** on {'; '.join(res.off_end_peaks)}: the area term of Eq. 59 "
            "outweighs friction on the taper, so the pressure falls upstream there "
            "(`PRESSURE_FALLS_UPSTREAM`, the thesis' known failure, §7.1) and the peak is not at "
            "the end of the flights; the screw section starts from the lower flight-end "
            "pressure (`screw_start` 'flight_end', the default; 'peak' starts it from the "
            "peak). A peak on a profile node is sampled by every method here; one inside a "
            "piece is found only by the closed form and the `ode` path (both solve g = 0), the "
            "rules of `bench/methods.py` see it only at their grid points (piece ends for "
            "Gauss–Legendre).")
    return [line for line in lines if line]


def _finest_line(rows: Sequence[Row], method: str, family_list: Sequence[Family]) -> str:
    sel = select(rows, method)
    if not sel:
        return ""
    finest = sel[-1].setting
    found = [(f.key, r) for f in family_list for r in select(rows, method, f.key, finest)]
    parts = [f"{key} {r.rel_err_peak:.0e} / {r.rel_err_torque:.0e}" for key, r in found]
    straight = [r.rel_err_peak for key, r in found if key == "straight"]
    tapered = [r.rel_err_peak for key, r in found if key != "straight"]
    if straight and tapered and max(tapered) > 100.0 * max(max(straight), 1e-15):
        why = ("on the tapered families the peak pressure is off as well, because ln σ̄ is summed "
               "over a taper where g varies.")
    else:
        why = ("the peak pressure stays near rounding level on every family run here (the peak "
               "of these scenes lies where ln σ̄ was summed over straight pieces only).")
    return (f"- **{method}** at its finest setting ({finest}), peak / torque error: "
            f"{'; '.join(parts)}. The torque carries the rule's O(Δz²) error everywhere (σ̄ is "
            f"exponential in z); on the straight plug g is constant, so the ln σ̄ sum is exact; "
            f"{why}")


def _gauss_line(rows: Sequence[Row], family_list: Sequence[Family]) -> str:
    sel = select(rows, "gauss_legendre")
    if not sel:
        return ""
    low = sel[0].setting
    parts = [f"{f.key} {r.worst_err:.0e}" for f in family_list
             for r in select(rows, "gauss_legendre", f.key, low)]
    return (f"- **gauss_legendre** at its lowest order ({low}), worst error: {'; '.join(parts)}; "
            "the rule converges geometrically, so one or two doublings of the order fix it "
            "(the model uses 16 nodes per piece, panelled on plug tapers).")


def _ode_line(rows: Sequence[Row], method: str) -> str:
    parts, above = [], []
    for setting in dict.fromkeys(r.setting for r in select(rows, method)):
        errs = [r.worst_err for r in select(rows, method, setting=setting)]
        worst = math.nan if any(math.isnan(e) for e in errs) else max(errs)
        parts.append(f"{setting} → {fmt_err(worst)}")
        rtol = float(setting.split("=")[1])
        if not math.isnan(worst) and worst > rtol:
            above.append(setting)
    tail = (f" Worst error exceeds the requested tolerance at {', '.join(above)}."
            if above else " The error stays below rtol everywhere.")
    return (f"- **{method}** (model `ode` path), worst error over families: "
            f"{'; '.join(parts)}.{tail}")


METHOD_NOTES = [
    "- `closed_form`: `model.evaluate(scene)` — the default: the whole chain for one scene "
    "(the batch assembly for a batch of one); the profile, the plug pieces and the warning "
    "messages are built on first use, so they are not in this time.",
    "- `rectangle`: the thesis' Eqs. 67/68 and 74/75 on a uniform grid of step Δz laid per linear "
    "piece of the profile: ln σ̄ by the midpoint rule of g, ΔT = dT/dx at the averages of the "
    "interval ends' radii, pitch and pressure, times Δz.",
    "- `trapezoid`: trapezoid rule with n intervals per piece for ∫g (cumulative) and both "
    "torque integrals.",
    "- `gauss_legendre`: one n-point rule per piece, no panelling; σ̄ at the plug-torque nodes "
    "from a nested n-point rule on [0, z].",
    "- `ode_*`: `model.evaluate(scene, method=\"ode\", ode=OdeOptions(method=M, rtol=r, "
    "atol=r·1e-4))`.",
    "- `batch`: `evaluate_batch` on N random scenes (φ_w 15–30°, φ_i 35–60°, backpressure "
    "50–500 kPa) over the family's geometry for the time; its errors are for the family's own "
    "scenes evaluated in one batch.",
    "- Grid methods are in `bench/methods.py`; their integrands g (Eq. 59) and f (Eq. 73) are "
    "written there from the equations (only 𝒜, ℬ, ψ_w come from `model.feedstock`), and the "
    "time includes reducing the scene to those terms.",
]


def write_markdown(res: Results, cfg: Config, family_list: Sequence[Family], path: Path) -> None:
    h = headline(res)
    lines = ["# Model benchmark: speed against accuracy", "",
             "Generated by `bench/model_bench.py`; numbers are from one run on the machine "
             "below.", "", *machine_lines(cfg), "", *target_lines(h), "", "## Summary", "",
             *summary_lines(res, h, family_list), "", "## Where methods fail", "",
             *failure_lines(res, family_list), "", "## Scenes", "",
             f"Backpressure {BACKPRESSURE_PA / 1e3:.0f} kPa for all; reference values "
             "(mpmath). Warnings are the model's own for the scene.", "",
             "| family | feedstock | peak [Pa] | peak x [m] | flight-end [Pa] | torque [N·m] "
             "| warnings |", "| --- | --- | --- | --- | --- | --- | --- |", *res.scene_notes, "",
             "## Methods", "", *METHOD_NOTES, "", "## Full results", "",
             f"All rows: [`{CSV_NAME}`]({CSV_NAME}) (time = median over the family's scenes, "
             "errors = worst over them).", "", f"![speed vs accuracy]({PNG_NAME})", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


README_START = "<!-- bench:model:start -->"
README_END = "<!-- bench:model:end -->"


def update_readme(res: Results, family_list: Sequence[Family], readme: Path) -> None:
    """Replace the README's benchmark block with this run's summary tables."""
    text = readme.read_text(encoding="utf-8")
    if README_START not in text or README_END not in text:
        return
    h = headline(res)
    block = [README_START, "", *target_lines(h), "", *summary_lines(res, h, family_list), "",
             f"Details, the chart and where each method fails: "
             f"[`docs/benchmarks/{MD_NAME}`](docs/benchmarks/{MD_NAME}).", "", README_END]
    head, rest = text.split(README_START, 1)
    tail = rest.split(README_END, 1)[1]
    readme.write_text(head + "\n".join(block) + tail, encoding="utf-8")


# ------------------------------------------------------------------------------------ main


def parse_args(argv: list[str] | None) -> Config:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help="fewer feedstocks, settings and repeats (< 30 s; smoke test)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"output directory (default: {DEFAULT_OUT})")
    args = parser.parse_args(argv)
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    if args.quick:
        return Config(True, budget_s=0.01, min_samples=3, batch_size=10_000, out_dir=args.out,
                      load_average=load)
    return Config(False, budget_s=0.25, min_samples=5, batch_size=100_000, out_dir=args.out,
                  load_average=load)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    start = time.perf_counter()
    family_list = families(cfg.quick)
    res = run(cfg)
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    print_table(res.rows)
    write_csv(res.rows, cfg.out_dir / CSV_NAME)
    plot(res.rows, family_list, cfg.out_dir / PNG_NAME)
    write_markdown(res, cfg, family_list, cfg.out_dir / MD_NAME)
    if not cfg.quick and cfg.out_dir.resolve() == DEFAULT_OUT.resolve():
        update_readme(res, family_list, DEFAULT_OUT.parents[1] / "README.md")
    print(f"\nwrote {CSV_NAME}, {PNG_NAME}, {MD_NAME} to {cfg.out_dir} "
          f"in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
