"""``plugwatch plot``: pressure and torque per length along x, drawn with matplotlib."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display: render to a file before pyplot picks a GUI backend
import matplotlib.pyplot as plt

from cli.errors import CliError
from cli.model_commands import load_scene
from model import ModelResult, Scene, evaluate


def run(args: argparse.Namespace) -> int:
    """Carry out ``plot``."""
    scene = load_scene(args)
    plot_result(evaluate(scene), scene, args.output)
    print(f"wrote {args.output}")
    return 0


def plot_result(result: ModelResult, scene: Scene, output: Path) -> None:
    """Pressure and torque per length along x, with hopper, screw and plug shaded."""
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
