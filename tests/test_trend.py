"""GET /v1/feeders/{id}/trend on both engines, against the service's own functions on a known
data set: the buckets are the planner's (GET .../readings?bucket=), the expected torque is k ×
the prediction history's model torque, the band the one its history says held, the plug
pressures the model's; a finer window gets a finer resolution, down to raw readings."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from alarm_fixtures import T0, healthy, iso, post


def get_trend(client: TestClient, headers: dict[str, str], fid: int, start_s: float,
              end_s: float, points: int = 1000) -> dict[str, Any]:
    r = client.get(f"/v1/feeders/{fid}/trend", headers=headers,
                   params={"start": iso(start_s), "end": iso(end_s), "points": points})
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    lengths = {k: len(v) for k, v in body.items() if isinstance(v, list) and k != "transitions"}
    assert set(lengths.values()) == {len(body["time_s"])}, lengths
    return body


def test_buckets_and_model_columns_match_the_services_functions(
        client: TestClient, reader: dict[str, str], ingester: dict[str, str],
        calibrated: dict[str, Any]) -> None:
    fid, k = calibrated["id"], calibrated["calibration"]["k"]
    post(client, ingester, fid, healthy(600, 3600))
    body = get_trend(client, reader, fid, 0, 3600, points=400)
    assert body["bucket_s"] == 10.0  # 1 s would be 3600 buckets
    start = body["start"]
    readings = client.get(f"/v1/feeders/{fid}/readings", headers=reader, params={
        "channel": "screw_torque_nm", "start": start, "end": iso(3600), "bucket": "10s"}).json()
    assert [b["mean"] for b in readings["buckets"]] == pytest.approx(
        body["screw_torque_nm_mean"], rel=1e-12)
    assert [b["min"] for b in readings["buckets"]] == body["screw_torque_nm_min"]
    assert [b["max"] for b in readings["buckets"]] == body["screw_torque_nm_max"]
    history = client.get(f"/v1/feeders/{fid}/prediction/history", headers=reader, params={
        "start": start, "end": iso(3600), "bucket": "10s"}).json()["points"]
    assert len(history) == len(body["time_s"])
    effective = T0 + timedelta(seconds=600)  # the calibration holds from its window's end
    after = [i for i, t in enumerate(body["time_s"]) if t >= effective.timestamp()]
    assert after and all(body["expected_torque_nm"][i] is None for i in range(after[0]))
    for i in after:
        assert body["expected_torque_nm"][i] == pytest.approx(
            k * history[i]["predicted_torque_nm"], rel=1e-12)
    bands = client.get(f"/v1/feeders/{fid}/band/history", headers=reader,
                       params={"start": iso(0), "end": iso(3600)}).json()
    assert bands, "the calibration put a band in force"
    for i in after:
        t = body["time_s"][i]
        held = [b for b in bands if _unix(b["time"]) <= t][-1]
        assert body["band_low_nm"][i] == pytest.approx(
            body["expected_torque_nm"][i] * held["lower_ratio"], rel=1e-12)
        assert body["band_high_nm"][i] == pytest.approx(
            body["expected_torque_nm"][i] * held["upper_ratio"], rel=1e-12)
    peak_per_pa = client.get(f"/v1/feeders/{fid}/prediction", headers=reader).json()[
        "result"]["peak_pressure_ratio"]
    for i in after:
        predicted = body["predicted_plug_pressure_pa"][i]
        assert predicted == pytest.approx(peak_per_pa * body["reactor_pressure_pa"][i],
                                          rel=1e-12)
        assert body["inferred_plug_pressure_pa"][i] == pytest.approx(
            predicted * body["screw_torque_nm_mean"][i] / body["expected_torque_nm"][i],
            rel=1e-12)
    limits = body["limits"]
    assert limits["torque_high_nm"] < limits["torque_high_high_nm"]
    assert limits["plug_pressure_high_pa"] is not None


def _unix(text: str) -> float:
    from datetime import datetime  # only here: the band history's times

    return datetime.fromisoformat(text).timestamp()


def test_a_finer_window_gets_a_finer_resolution(client: TestClient, reader: dict[str, str],
                                                ingester: dict[str, str],
                                                calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    post(client, ingester, fid, healthy(600, 1800))
    widths = [get_trend(client, reader, fid, 1800 - span, 1800)["bucket_s"]
              for span in (30 * 86400, 86400, 3600, 600)]
    assert widths == [3600.0, 600.0, 5.0, 0.0]  # 1 h, 10 min, 5 s rollups; then raw
    assert [get_trend(client, reader, fid, 0, 1800, points=n)["bucket_s"]
            for n in (10, 100, 300, 1000, 2000)] == [600.0, 60.0, 10.0, 5.0, 0.0]  # wider: finer
    raw = get_trend(client, reader, fid, 1200, 1800)
    torque = [v for v in raw["screw_torque_nm_mean"] if v is not None]
    assert len(torque) == 600 and len(raw["time_s"]) == 1200  # torque on the half second
    assert raw["expected_torque_nm"][1] is not None  # reactor pressure carried to the torque


def test_a_month_reads_rollups_and_shows_the_alarm_transitions(
        client: TestClient, reader: dict[str, str], ingester: dict[str, str],
        calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    post(client, ingester, fid, healthy(600, 660, factor=2.0) + healthy(660, 3600))
    body = get_trend(client, reader, fid, 3600 - 30 * 86400, 3600)
    assert body["bucket_s"] == 3600.0
    counts = client.get(f"/v1/feeders/{fid}/readings", headers=reader, params={
        "channel": "screw_torque_nm", "start": body["start"], "end": iso(3600),
        "bucket": "1h"}).json()["buckets"]
    assert [b["mean"] for b in counts] == pytest.approx(
        [v for v in body["screw_torque_nm_mean"] if v is not None], rel=1e-12)
    journal = client.get("/v1/alarms/journal", headers=reader,
                         params={"start": body["start"], "feeder_id": fid}).json()
    assert journal and body["transitions"] == journal


@pytest.mark.parametrize(("params", "field"), [
    ({"start": iso(-31 * 86400), "end": iso(0)}, "query.start"),
    ({"start": iso(10), "end": iso(0)}, "query.start"),
    ({"points": 9}, "query.points"),
    ({"points": 5001}, "query.points")])
def test_a_bad_window_is_422_naming_the_field(client: TestClient, reader: dict[str, str],
                                              feeder: dict[str, Any], params: dict[str, Any],
                                              field: str) -> None:
    r = client.get(f"/v1/feeders/{feeder['id']}/trend", headers=reader, params=params)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == field
