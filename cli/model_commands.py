"""The model's commands: ``plugwatch predict`` and ``plugwatch sweep``."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from cli.errors import CliError
from model import (
    ModelResult,
    OdeOptions,
    Scene,
    demo_scene,
    evaluate,
    scene_from_dict,
    sweep_scene,
)


def load_scene(args: argparse.Namespace) -> Scene:
    """The scene named on the command line (a JSON file, or a demo variant), with
    ``--screw-start`` applied."""
    scene = read_scene(args)
    if args.screw_start:
        scene = dataclasses.replace(scene, screw_start=args.screw_start)
    return scene


def read_scene(args: argparse.Namespace) -> Scene:
    if args.demo or args.scene is None:
        return demo_scene(args.demo or "straight")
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


def format_sweep(scene: Scene, fmt: str) -> str:
    """The 27-case sweep over ``scene`` as a table, JSON or CSV."""
    rows = sweep_scene(scene)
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


def run(args: argparse.Namespace) -> int:
    """Carry out ``predict`` or ``sweep``."""
    if args.command == "predict":
        scene = load_scene(args)
        result = evaluate(scene, method=args.method, ode=OdeOptions(rtol=args.rtol))
        print(format_table(result) if args.format == "table"
              else json.dumps(result.as_dict(), indent=2))
    else:
        print(format_sweep(load_scene(args), args.format))
    return 0
