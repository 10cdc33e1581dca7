"""The plugwatch CLI: JSON and table output, exit code 2 with one line on bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cli import main
from model import demo_scene, evaluate

DEMO_JSON = {
    "geometry": {"nodes": [{"x_m": 0.0, "case_radius_m": 0.038, "shaft_radius_m": 0.016},
                           {"x_m": 0.25, "case_radius_m": 0.038, "shaft_radius_m": 0.016},
                           {"x_m": 0.33, "case_radius_m": 0.026, "shaft_radius_m": 0.016},
                           {"x_m": 0.5, "case_radius_m": 0.025, "shaft_radius_m": 0.016}],
                 "hopper_end_m": 0.15, "flight_end_m": 0.33, "pitch_m": 0.0508,
                 "flight_thickness_m": 0.0064},
    "feedstock": {"wall_friction_angle_deg": 21.8, "internal_friction_angle_deg": 50.0,
                  "walker_case": 1.0, "walker_shaft": 1.0},
    "backpressure_pa": 273000, "trailing_flight": True, "screw_speed_rad_s": 5.0,
}


def write(tmp_path: Path, data: object) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def test_predict_prints_the_result_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["predict", str(write(tmp_path, DEMO_JSON))]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["torque_nm"]) == {"plug", "screw", "total"}
    assert out["torque_nm"]["total"] == pytest.approx(out["torque_nm"]["plug"]
                                                      + out["torque_nm"]["screw"], rel=1e-15)
    assert out["power_w"] == pytest.approx(out["torque_nm"]["total"] * 5.0, rel=1e-15)
    lengths = {len(out["profile"][k]) for k in ("x_m", "pressure_pa", "torque_per_length_nm_per_m")}
    assert len(lengths) == 1
    assert {0.0, 0.25, 0.33, 0.5} <= set(out["profile"]["x_m"])
    assert out["warnings"] == []
    rough = {**DEMO_JSON, "feedstock": {"wall_friction_angle_deg": 55.0,
                                        "internal_friction_angle_deg": 50.0}}
    assert main(["predict", str(write(tmp_path, rough))]) == 0
    warnings = json.loads(capsys.readouterr().out)["warnings"]
    assert warnings[0]["code"] == "WALL_FRICTION_CAPPED" and "φ_i" in warnings[0]["message"]


def test_predict_demo_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["predict", "--demo", "--format", "table"]) == 0
    out = capsys.readouterr().out
    assert f"{evaluate(demo_scene()).torque.total_nm:12.3f}" in out


@pytest.mark.parametrize(("data", "message"), [
    ({**DEMO_JSON, "backpressure_pa": -5}, "backpressure_pa: must be >= 0"),
    ({**DEMO_JSON, "backpressure_pa": "high"}, "backpressure_pa: input should be a valid number"),
    ({**DEMO_JSON, "feedstock": {"wall_friction_angle_deg": 20}},
     "feedstock.internal_friction_angle_deg: field required"),
    ("{not json", "not valid JSON"),
    ({**DEMO_JSON, "geometry": {**DEMO_JSON["geometry"], "flight_end_m": 0.9}},  # type: ignore[dict-item]
     "geometry.flight_end_m: must not exceed"),
    ([1, 2], "scene: input should be a valid dictionary"),
])
def test_bad_scene_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         data: object, message: str) -> None:
    assert main(["predict", str(write(tmp_path, data))]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message.lower() in err.lower()


def test_missing_file_and_bad_usage_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["predict", "/nonexistent/scene.json"]) == 2
    assert "cannot read" in capsys.readouterr().err
    with pytest.raises(SystemExit) as caught:
        main(["predict"])
    assert caught.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_plot_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "profile.png"
    assert main(["plot", "--demo", "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_prints_27_rows(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "--format", "csv"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 28 and lines[0].startswith("backpressure_kpa")


def test_console_script_runs_as_a_process() -> None:
    """The installed entry point, as a user runs it."""
    exe = Path(sys.executable).with_name("plugwatch")
    done = subprocess.run([str(exe), "predict", "--demo"], capture_output=True, text=True,
                          check=False, timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["peak_pressure_pa"] > 273000


def test_bench_model_quick_writes_its_figures(tmp_path: Path) -> None:
    """`plugwatch bench model --quick` runs the benchmark and writes CSV, PNG and markdown."""
    exe = Path(sys.executable).with_name("plugwatch")
    done = subprocess.run([str(exe), "bench", "model", "--quick", "--out", str(tmp_path)],
                          capture_output=True, text=True, check=False, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = (tmp_path / "model_speed_accuracy.csv").read_text().splitlines()
    assert rows[0].startswith("family,method,setting,seconds_per_eval")
    assert any(",closed_form," in r for r in rows)
    assert (tmp_path / "model_speed_accuracy.png").read_bytes()[:4] == b"\x89PNG"
    assert "Targets" in (tmp_path / "model_bench.md").read_text()


def test_demo_variants_screw_start_and_a_sweep_over_any_scene(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--demo converging`` shows the thesis' converging-plug failure (§7.1); ``--screw-start
    peak`` starts Eq. 63 from the peak, so the screw torque scales by peak / flight-end pressure
    exactly (Eq. 63 is linear in P_max); ``sweep SCENE`` runs the 27 cases over that scene."""
    assert main(["predict", "--demo", "converging"]) == 0
    flight_end = json.loads(capsys.readouterr().out)
    assert "PRESSURE_FALLS_UPSTREAM" in {w["code"] for w in flight_end["warnings"]}
    assert main(["predict", "--demo", "converging", "--screw-start", "peak"]) == 0
    peak = json.loads(capsys.readouterr().out)
    assert (flight_end["screw_start"], peak["screw_start"]) == ("flight_end", "peak")
    ratio = peak["peak_pressure_pa"] / flight_end["flight_end_pressure_pa"]
    assert ratio > 1.0
    assert peak["torque_nm"]["screw"] == pytest.approx(flight_end["torque_nm"]["screw"] * ratio,
                                                       rel=1e-12)
    assert peak["torque_nm"]["plug"] == pytest.approx(flight_end["torque_nm"]["plug"], rel=1e-15)
    scene = write(tmp_path, DEMO_JSON)
    assert main(["sweep", str(scene), "--format", "json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 27 and {r["backpressure_pa"] for r in rows} == {250e3, 500e3, 1000e3}
    assert main(["sweep", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out) != rows  # the demo's geometry differs from DEMO_JSON
    with pytest.raises(SystemExit) as caught:
        main(["predict", "--demo", "bogus"])
    assert caught.value.code == 2 and "converging" in capsys.readouterr().err
