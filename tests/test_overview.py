"""GET /v1/overview on both engines: each tile's figures are the ones the feeder's own
endpoints (status, band, prediction) and the alarm rules give, the worst alarm is the
annunciated one of highest priority, and a feeder without data is a tile of nulls."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from alarm_fixtures import UNIT_NM_PER_PA, K, P, healthy, post
from conftest import DEMO_GEOMETRY_JSON, DRIVE_JSON
from core.drive import Drive
from service.alarms.rules import RULESET


def post_now(client: TestClient, headers: dict[str, str], fid: int, torque_nm: float) -> None:
    now = datetime.now(UTC)
    r = client.post("/v1/readings", headers=headers, json={"readings": [
        {"feeder_id": fid, "time": (now - timedelta(seconds=2)).isoformat(),
         "channel": "reactor_pressure_pa", "value": P},
        {"feeder_id": fid, "time": (now - timedelta(seconds=2)).isoformat(),
         "channel": "screw_speed_rad_s", "value": 5.0},
        {"feeder_id": fid, "time": (now - timedelta(seconds=1)).isoformat(),
         "channel": "screw_torque_nm", "value": torque_nm}]})
    assert r.status_code == 200, r.text


def test_a_tile_shows_the_feeders_own_figures(client: TestClient, reader: dict[str, str],
                                              ingester: dict[str, str],
                                              calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    post(client, ingester, fid, healthy(600, 660, factor=2.0))  # seizure_torque_above_model
    post_now(client, ingester, fid, 2.0 * K * UNIT_NM_PER_PA * P)
    r = client.get("/v1/overview", headers=reader)
    assert r.status_code == 200, r.text
    [tile] = r.json()["feeders"]
    status = client.get(f"/v1/feeders/{fid}/status", headers=reader).json()
    band = client.get(f"/v1/feeders/{fid}/band", headers=reader).json()
    prediction = client.get(f"/v1/feeders/{fid}/prediction", headers=reader).json()
    for channel in ("screw_torque_nm", "reactor_pressure_pa", "screw_speed_rad_s"):
        assert tile[channel]["value"] == status["channels"][channel]["value"]
        assert tile[channel]["time"] == status["channels"][channel]["time"]
        assert 0 <= tile[channel]["age_s"] < 60
    assert tile["stale"] is False and tile["name"] == calibrated["name"]
    assert tile["expected_torque_nm"] == pytest.approx(band["expected_torque_nm"], rel=1e-12)
    assert tile["band_low_nm"] == pytest.approx(band["lower_torque_nm"], rel=1e-12)
    assert tile["band_high_nm"] == pytest.approx(band["upper_torque_nm"], rel=1e-12)
    peak = prediction["result"]["peak_pressure_pa"]
    assert tile["predicted_plug_pressure_pa"] == pytest.approx(peak, rel=1e-12)
    assert tile["inferred_plug_pressure_pa"] == pytest.approx(
        peak * tile["screw_torque_nm"]["value"] / band["expected_torque_nm"], rel=1e-12)
    rated_nm = Drive(**DRIVE_JSON).rated_screw_torque_nm
    defaults = RULESET.configs(None)
    assert tile["torque_high_nm"] == pytest.approx(
        defaults["seizure_torque_high"].limit * rated_nm)
    assert tile["torque_high_high_nm"] == pytest.approx(
        defaults["seizure_torque_high_high"].limit * rated_nm)
    assert tile["plug_pressure_limit_pa"] == pytest.approx(
        defaults["seizure_plug_pressure"].limit * calibrated["max_plug_pressure_pa"])
    alarms = client.get("/v1/alarms", headers=reader).json()
    assert alarms, "the doubled torque raised an alarm"
    counts = {p: sum(a["priority"] == p for a in alarms) for p in ("critical", "high",
                                                                    "medium", "low")}
    assert tile["active_alarm_counts"] == counts
    ranked = sorted(alarms, key=lambda a: (["critical", "high", "medium", "low"].index(
        a["priority"]), -datetime.fromisoformat(a["changed"]).timestamp()))
    assert tile["worst_alarm"] == ranked[0]


def test_a_feeder_without_data_is_a_stale_tile_of_nulls(client: TestClient,
                                                        admin: dict[str, str],
                                                        reader: dict[str, str],
                                                        calibrated: dict[str, Any]) -> None:
    made = client.post("/v1/feeders", headers=admin, json={
        "name": "feeder B", "geometry": DEMO_GEOMETRY_JSON, "drive": DRIVE_JSON})
    assert made.status_code == 201, made.text
    tiles = client.get("/v1/overview", headers=reader).json()["feeders"]
    assert [t["feeder_id"] for t in tiles] == [calibrated["id"], made.json()["id"]]
    empty = tiles[1]
    assert empty["stale"] is True and empty["worst_alarm"] is None
    assert all(empty[k] is None for k in (
        "screw_torque_nm", "reactor_pressure_pa", "screw_speed_rad_s", "expected_torque_nm",
        "band_low_nm", "band_high_nm", "inferred_plug_pressure_pa", "plug_pressure_limit_pa"))
    assert empty["active_alarm_counts"] == {"critical": 0, "high": 0, "medium": 0, "low": 0}
    assert tiles[0]["stale"] is True  # its readings are two hours old


def test_an_empty_plant_is_an_empty_overview(client: TestClient, reader: dict[str, str]) -> None:
    r = client.get("/v1/overview", headers=reader)
    assert r.status_code == 200 and r.json()["feeders"] == []
