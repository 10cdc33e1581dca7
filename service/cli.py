"""The ``plugwatch`` command line.

Every bad input exits with code 2 and one line on stderr naming the field and the reason.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import runpy
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from adapters.base import AdapterError
from model import (
    METHODS,
    ModelError,
    ModelResult,
    OdeOptions,
    Scene,
    demo_scene,
    evaluate,
    scene_from_dict,
    thesis_sweep,
)
from service.auth import SCOPES

EXIT_USAGE = 2


class ServiceCliError(Exception):
    """A service command that cannot run as asked (bad settings, schema behind head)."""


class CliError(Exception):
    """A bad input: reported on one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"plugwatch: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="plugwatch", description="PlugWatch: compression screw feeder model "
                     "and monitoring service.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    predict = commands.add_parser("predict", help="evaluate the model for a scene")
    _scene_arguments(predict)
    predict.add_argument("--format", choices=("json", "table"), default="json")
    predict.add_argument("--method", choices=METHODS, default="closed_form")
    predict.add_argument("--rtol", type=float, default=OdeOptions.rtol,
                         help="relative tolerance of the ode method [-]")

    plot = commands.add_parser("plot", help="draw pressure and torque per length along x")
    _scene_arguments(plot)
    plot.add_argument("-o", "--output", required=True, type=Path, help="PNG file to write")

    sweep = commands.add_parser("sweep", help="the thesis' 27-case sensitivity sweep")
    sweep.add_argument("--format", choices=("table", "json", "csv"), default="table")

    serve = commands.add_parser("serve", help="run the REST service (uvicorn)")
    serve.add_argument("--host", help="bind address (default PLUGWATCH_HOST or 127.0.0.1)")
    serve.add_argument("--port", type=int, help="port (default PLUGWATCH_PORT or 8000)")
    serve.add_argument("--demo", action="store_true",
                       help="seed the demo feeder and feedstock, print a fresh admin key and "
                       "feed the demo feeder from the simulated plant")
    serve.add_argument("--simulate", default="steady", metavar="SCENARIO",
                       help="with --demo: the simulator's scenario (default steady; 'none': "
                       "no simulator)")

    db = commands.add_parser("db", help="database schema (Alembic)")
    db.add_argument("action", choices=("upgrade", "downgrade", "current"))
    db.add_argument("revision", nargs="?", help="target revision (head / base by default)")

    commands.add_parser("dispatch", help="deliver webhooks (a worker beside plugwatch serve)")
    from service.adapter_commands import add_parsers

    add_parsers(commands)

    keys = commands.add_parser("keys", help="API keys")
    keys.add_argument("action", choices=("create",))
    keys.add_argument("--scope", action="append", required=True, choices=SCOPES,
                      help="read, ingest or admin; repeat for several")
    keys.add_argument("--name", default="cli", help="who or what the key is for")

    bench = commands.add_parser("bench", help="run a benchmark")
    bench.add_argument("target", choices=tuple(BENCHES))
    bench.add_argument("--quick", action="store_true", help="fewer repeats and settings")
    bench.add_argument("--out", type=Path, help="output directory (default: docs/benchmarks)")
    return parser


def _scene_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("scene", nargs="?", type=Path, help="scene JSON file (SI units)")
    group.add_argument("--demo", action="store_true", help="use the shipped demo feeder")


def load_scene(args: argparse.Namespace) -> Scene:
    """The scene named on the command line (a JSON file, or the demo)."""
    if args.demo:
        return demo_scene()
    path: Path = args.scene
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise CliError(f"{path}: cannot read ({error.strerror})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CliError(f"{path}: not valid JSON ({error})") from None
    return scene_from_dict(data)


def format_table(result: ModelResult) -> str:
    """A result as a table for people."""
    t, u = result.torque, result.per_unit
    rows = [
        ("backpressure", f"{result.backpressure_pa / 1e3:12.2f}", "kPa"),
        ("peak pressure", f"{result.peak_pressure_pa / 1e3:12.2f}",
         f"kPa at x = {result.peak_x_m:.4f} m ({u.peak_pressure_ratio:.4g} × backpressure)"),
        ("flight-end pressure", f"{result.flight_end_pressure_pa / 1e3:12.2f}", "kPa"),
        ("torque, plug shaft", f"{t.plug_shaft_nm:12.3f}", "N·m"),
        ("torque, screw shaft", f"{t.screw_shaft_nm:12.3f}", "N·m"),
        ("torque, leading flights", f"{t.screw_leading_flight_nm:12.3f}", "N·m"),
        ("torque, trailing flights", f"{t.screw_trailing_flight_nm:12.3f}", "N·m"),
        ("torque, total", f"{t.total_nm:12.3f}", "N·m"),
        ("power", "           -" if result.power_w is None else f"{result.power_w:12.1f}", "W"),
        ("ψ_w (Eq. 33)", f"{result.psi_w:12.5f}", "-"),
    ]
    lines = [f"{name:<26}{value} {unit}" for name, value, unit in rows]
    for piece in result.plug_pieces:
        lines.append(f"plug {piece.x_up_m:.4f}-{piece.x_down_m:.4f} m: α = "
                     f"{piece.taper_half_angle_deg:.2f}°, g = {piece.growth_down_per_m:.4g}..."
                     f"{piece.growth_up_per_m:.4g} 1/m, ratio {piece.pressure_ratio:.4g}")
    lines += [f"warning {w.code}: {w.message}" for w in result.warnings]
    return "\n".join(lines)


def format_sweep(fmt: str) -> str:
    """The 27-case sweep as a table, JSON or CSV."""
    rows = thesis_sweep()
    if fmt == "json":
        return json.dumps([dataclasses.asdict(row) for row in rows], indent=2)
    header = ("backpressure_kpa", "pitch_mm", "phi_i_deg", "peak_pressure_kpa", "plug_torque_nm",
              "screw_torque_nm", "total_torque_nm", "modified_total_torque_nm")
    values = [(r.backpressure_pa / 1e3, r.pitch_m * 1e3, r.internal_friction_angle_deg,
               r.peak_pressure_pa / 1e3, r.plug_torque_nm, r.screw_torque_nm, r.total_torque_nm,
               r.modified_total_torque_nm) for r in rows]
    if fmt == "csv":
        return "\n".join([",".join(header), *(",".join(f"{v:.6g}" for v in row)
                                              for row in values)])
    widths = [max(len(h), 10) for h in header]
    lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
    lines += ["  ".join(f"{v:{w}.2f}" for v, w in zip(row, widths, strict=True))
              for row in values]
    return "\n".join(lines)


def plot_result(result: ModelResult, scene: Scene, output: Path) -> None:
    """Pressure and torque per length along x, with hopper, screw and plug shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = scene.geometry
    fig, (ax_p, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    p = result.profile
    ax_p.plot(p.x_m, p.pressure_pa / 1e3, color="tab:blue")
    ax_p.set_ylabel("pressure [kPa]")
    ax_t.plot(p.x_m, p.torque_per_length_nm_per_m, color="tab:red")
    ax_t.set_ylabel("dT/dx [N·m/m]")
    ax_t.set_xlabel("x from hopper inlet [m]")
    spans = ((g.nodes[0].x_m, g.hopper_end_m, "hopper", "0.93"),
             (g.hopper_end_m, g.flight_end_m, "screw", "0.85"),
             (g.flight_end_m, g.outlet_m, "plug", "0.75"))
    for ax in (ax_p, ax_t):
        for lo, hi, label, shade in spans:
            if hi > lo:
                ax.axvspan(lo, hi, color=shade, zorder=0, label=label if ax is ax_p else None)
        ax.grid(alpha=0.3)
    ax_p.legend(loc="upper left")
    ax_p.set_title(f"{scene.feedstock.name}: backpressure {scene.backpressure_pa / 1e3:.0f} kPa, "
                   f"total torque {result.torque.total_nm:.1f} N·m")
    fig.tight_layout()
    try:
        fig.savefig(output, dpi=120)
    except OSError as error:
        raise CliError(f"{output}: cannot write ({error.strerror})") from None
    finally:
        plt.close(fig)


BENCHES = {"model": "model_bench.py", "ingest": "ingest_bench.py", "can": "can_bench.py",
           "alarms": "alarm_bench.py", "tuning": "tuning_chart.py"}
"""``plugwatch bench TARGET`` → the script in bench/ it runs"""


def run_bench(args: argparse.Namespace) -> int:
    script = Path(__file__).resolve().parents[1] / "bench" / BENCHES[args.target]
    if not script.is_file():
        raise CliError(f"{script}: benchmark script not found (run from a source checkout)")
    namespace = runpy.run_path(str(script))
    main = namespace["main"]
    argv = (["--quick"] if args.quick else []) + (["--out", str(args.out)] if args.out else [])
    return int(main(argv))


def run(args: argparse.Namespace) -> int:
    if args.command == "predict":
        scene = load_scene(args)
        result = evaluate(scene, method=args.method, ode=OdeOptions(rtol=args.rtol))
        print(format_table(result) if args.format == "table"
              else json.dumps(result.as_dict(), indent=2))
    elif args.command == "plot":
        scene = load_scene(args)
        plot_result(evaluate(scene), scene, args.output)
        print(f"wrote {args.output}")
    elif args.command == "sweep":
        print(format_sweep(args.format))
    elif args.command == "bench":
        return run_bench(args)
    elif args.command in ("simulate", "replay", "ingest"):
        from service.adapter_commands import run as run_adapter

        return run_adapter(args)
    else:
        from service import commands

        return commands.run(args)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except (CliError, ModelError, ServiceCliError, AdapterError) as error:
        print(f"plugwatch: error: {error}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
