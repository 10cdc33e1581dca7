"""Predictions through the API equal the model for the feeder's feedstock and reactor pressure."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from conftest import DEMO_GEOMETRY_JSON, FEEDSTOCK_JSON
from model import Feedstock, Scene, evaluate, scene_from_dict

T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)


def at(seconds: float) -> str:
    return (T0 + timedelta(seconds=seconds)).isoformat()


def post(client: TestClient, headers: dict[str, str], fid: int,
         rows: Sequence[tuple[float, str, float]]) -> None:
    r = client.post("/v1/readings", json={"readings": [
        {"feeder_id": fid, "time": at(s), "channel": c, "value": v} for s, c, v in rows]},
        headers=headers)
    assert r.status_code == 200, r.text


def model_scene(backpressure_pa: float, phi_i: float = 50.0) -> Scene:
    scene = scene_from_dict({"geometry": DEMO_GEOMETRY_JSON, "feedstock": {
        "wall_friction_angle_deg": 21.8, "internal_friction_angle_deg": phi_i},
        "backpressure_pa": backpressure_pa})
    return Scene(scene.geometry, Feedstock(21.8, phi_i), backpressure_pa)


def test_prediction_uses_the_latest_reactor_pressure(client: TestClient, reader: dict[str, str],
                                                     ingester: dict[str, str],
                                                     feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    post(client, ingester, fid, [(0, "reactor_pressure_pa", 2.0e5), (60, "reactor_pressure_pa",
                                                                     3.0e5)])
    r = client.get(f"/v1/feeders/{fid}/prediction", params={"at": at(30)}, headers=reader)
    assert r.status_code == 200, r.text
    body = r.json()
    expected = evaluate(model_scene(2.0e5))
    assert body["reactor_pressure_pa"] == 2.0e5
    assert body["result"]["torque_nm"]["total"] == pytest.approx(expected.torque.total_nm,
                                                                 rel=1e-13)
    assert body["result"]["peak_pressure_pa"] == pytest.approx(expected.peak_pressure_pa,
                                                               rel=1e-13)
    later = client.get(f"/v1/feeders/{fid}/prediction", params={"at": at(90)}, headers=reader)
    assert later.json()["result"]["torque_nm"]["total"] == pytest.approx(
        1.5 * body["result"]["torque_nm"]["total"], rel=1e-13)


def test_prediction_follows_the_feedstock_history(client: TestClient, admin: dict[str, str],
                                                  ingester: dict[str, str],
                                                  feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    post(client, ingester, fid, [(0, "reactor_pressure_pa", 2.5e5)])
    straw = client.post("/v1/feedstocks", json={**FEEDSTOCK_JSON, "name": "straw",
                                                "internal_friction_angle_deg": 62.5},
                        headers=admin).json()
    client.post(f"/v1/feeders/{fid}/feedstock", json={"feedstock_id": straw["id"],
                                                      "at": at(100)}, headers=admin)
    before = client.get(f"/v1/feeders/{fid}/prediction", params={"at": at(50)},
                        headers=admin).json()
    after = client.get(f"/v1/feeders/{fid}/prediction", params={"at": at(150)},
                       headers=admin).json()
    assert before["feedstock"]["name"] == "corn stover"
    assert after["feedstock"]["name"] == "straw"
    assert after["result"]["torque_nm"]["total"] == pytest.approx(
        evaluate(model_scene(2.5e5, 62.5)).torque.total_nm, rel=1e-13)


def test_missing_inputs_say_what_to_supply(client: TestClient, reader: dict[str, str],
                                           feeder: dict[str, Any]) -> None:
    r = client.get(f"/v1/feeders/{feeder['id']}/prediction", headers=reader)
    assert r.status_code == 409 and "reactor_pressure_pa" in r.json()["detail"]


def test_history_compares_measured_and_predicted_torque(client: TestClient,
                                                        reader: dict[str, str],
                                                        ingester: dict[str, str],
                                                        feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    unit = evaluate(model_scene(1.0)).torque.total_nm
    rows = []
    for minute in range(3):
        p = 2e5 + 1e5 * minute
        for s in range(0, 60, 10):
            rows += [(minute * 60 + s, "reactor_pressure_pa", p),
                     (minute * 60 + s + 1, "screw_torque_nm", 0.2 * unit * p)]
    post(client, ingester, fid, rows)
    r = client.get(f"/v1/feeders/{fid}/prediction/history",
                   params={"start": at(0), "end": at(180), "bucket": "1m"}, headers=reader)
    points = r.json()["points"]
    assert len(points) == 3
    for minute, point in enumerate(points):
        assert point["predicted_torque_nm"] == pytest.approx(unit * (2e5 + 1e5 * minute),
                                                             rel=1e-12)
        assert point["ratio"] == pytest.approx(0.2, rel=1e-12)  # the thesis' overprediction


def test_stateless_model_evaluate(client: TestClient, reader: dict[str, str]) -> None:
    scene = {"geometry": DEMO_GEOMETRY_JSON, "feedstock": {"wall_friction_angle_deg": 21.8,
                                                            "internal_friction_angle_deg": 50.0},
             "backpressure_pa": 273000, "screw_speed_rad_s": 5.0}
    r = client.post("/v1/model/evaluate", json=scene, headers=reader)
    assert r.status_code == 200
    assert r.json()["power_w"] == pytest.approx(5.0 * r.json()["torque_nm"]["total"])
    bad = client.post("/v1/model/evaluate", json={**scene, "backpressure_pa": -1}, headers=reader)
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "body.backpressure_pa"


def test_status_gives_latest_values_ages_and_prediction(client: TestClient,
                                                        reader: dict[str, str],
                                                        ingester: dict[str, str],
                                                        feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    now = datetime.now(UTC)
    r = client.post("/v1/readings", json={"readings": [
        {"feeder_id": fid, "time": (now - timedelta(seconds=s)).isoformat(),
         "channel": "reactor_pressure_pa", "value": 1e5 + s} for s in (1, 5)]}, headers=ingester)
    assert r.status_code == 200
    status = client.get(f"/v1/feeders/{fid}/status", headers=reader).json()
    channel = status["channels"]["reactor_pressure_pa"]
    assert channel["value"] == 1e5 + 1 and 0.9 < channel["age_s"] < 30
    assert status["prediction"]["reactor_pressure_pa"] == 1e5 + 1
