"""Crafted reading streams for the alarm tests: a plant whose true torque is K × the model."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime, timedelta

from fastapi.testclient import TestClient

from conftest import DEMO_GEOMETRY_JSON
from model import Feedstock, Scene, evaluate, scene_from_dict

T0 = (datetime.now(UTC) - timedelta(hours=2)).replace(microsecond=0)
P = 2.5e5
UNIT_NM_PER_PA = evaluate(Scene(scene_from_dict({
    "geometry": DEMO_GEOMETRY_JSON, "feedstock": {"wall_friction_angle_deg": 21.8,
                                                  "internal_friction_angle_deg": 50.0},
    "backpressure_pa": 1.0}).geometry, Feedstock(21.8, 50.0), 1.0)).torque.total_nm
K = 0.3
"""The plant's true measured / model ratio (the model overpredicts)"""


def iso(seconds: float) -> str:
    return (T0 + timedelta(seconds=seconds)).isoformat()


def post(client: TestClient, headers: dict[str, str], fid: int,
         rows: Sequence[tuple[float, str, float]]) -> None:
    for i in range(0, len(rows), 5000):
        r = client.post("/v1/readings", headers=headers, json={"readings": [
            {"feeder_id": fid, "time": iso(t), "channel": c, "value": v}
            for t, c, v in rows[i:i + 5000]]})
        assert r.status_code == 200, r.text


def healthy(start_s: float, end_s: float, factor: float = 1.0) -> list[tuple[float, str, float]]:
    """1 Hz torque at K × model (with a small ripple), pressure and speed steady."""
    rows: list[tuple[float, str, float]] = []
    for i, t in enumerate(range(int(start_s), int(end_s))):
        ripple = 1.0 + 0.01 * ((i % 5) - 2)
        rows += [(t, "reactor_pressure_pa", P + (i % 3)),
                 (t, "screw_speed_rad_s", 5.0 + 0.01 * (i % 2)),
                 (t + 0.5, "screw_torque_nm", factor * K * UNIT_NM_PER_PA * P * ripple)]
    return rows


