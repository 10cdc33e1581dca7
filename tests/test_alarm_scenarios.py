"""Alarm scenarios through the API on both engines: crafted reading streams → exact transitions."""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from alarm_fixtures import K, P, healthy, iso, post


def journal(client: TestClient, headers: dict[str, str], rule: str) -> list[tuple[str, str]]:
    r = client.get("/v1/alarms/journal", headers=headers, params={"rule": rule, "start": iso(0)})
    return [(j["event"], j["state"]) for j in r.json()]


def test_calibration_recovers_the_plants_ratio(calibrated: dict[str, Any]) -> None:
    """k = median(measured / model) over healthy buckets: the simulated plant's 0.3."""
    cal = calibrated["calibration"]
    assert cal["k"] == pytest.approx(K, rel=2e-3)
    assert 0 <= cal["spread"] < 0.02 and cal["samples"] >= 50
    assert cal["accepted_by"].startswith("key:test")


def test_densifying_plug_raises_seizure_then_ack_and_return(client: TestClient,
                                                            admin: dict[str, str],
                                                            reader: dict[str, str],
                                                            operator: dict[str, str],
                                                            ingester: dict[str, str],
                                                            calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    # the plug densifies at steady reactor pressure: torque doubles, past the provisional band
    post(client, ingester, fid, healthy(600, 660, factor=2.0))
    active = client.get("/v1/alarms", headers=reader).json()
    assert [(a["rule"], a["state"]) for a in active] == [
        ("seizure_torque_above_model", "unacknowledged")]
    assert active[0]["active_since"] == iso(610.5).replace("+00:00", "Z")  # 10 s on-delay
    ack = client.post(f"/v1/alarms/{fid}/seizure_torque_above_model/acknowledge",
                      headers=operator, json={"comment": "operator reducing feed"})
    assert ack.status_code == 200 and ack.json()["state"] == "acknowledged"
    assert ack.json()["message"] == active[0]["message"]  # the condition's, not the comment
    post(client, ingester, fid, healthy(660, 700))
    assert client.get("/v1/alarms", headers=reader).json() == []
    assert journal(client, reader, "seizure_torque_above_model") == [
        ("activated", "unacknowledged"), ("acknowledged", "acknowledged"),
        ("comment", "acknowledged"), ("cleared", "normal")]
    entries = client.get("/v1/alarms/journal", headers=reader, params={
        "rule": "seizure_torque_above_model", "start": iso(0)}).json()
    assert entries[0]["value"] > entries[0]["limit"] and entries[1]["actor"].startswith("key:")


def test_starved_feed_raises_blowback_while_running(client: TestClient, reader: dict[str, str],
                                                    ingester: dict[str, str],
                                                    calibrated: dict[str, Any]) -> None:
    """A clogging chute: the screw runs free, torque well below the model band."""
    post(client, ingester, calibrated["id"], healthy(600, 640, factor=0.35))
    rules = {a["rule"] for a in client.get("/v1/alarms", headers=reader).json()}
    assert rules == {"blowback_torque_below_model", "blowback_plug_loose"}


def test_shelve_and_out_of_service_need_admin(client: TestClient, admin: dict[str, str],
                                              reader: dict[str, str], operator: dict[str, str],
                                              ingester: dict[str, str],
                                              calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    rule = "seizure_torque_above_model"
    body = {"reason": "sensor recalibration", "duration_s": 600}
    assert client.post(f"/v1/alarms/{fid}/{rule}/shelve", headers=reader,
                       json=body).status_code == 403
    shelved = client.post(f"/v1/alarms/{fid}/{rule}/shelve", headers=admin, json=body)
    assert shelved.json()["state"] == "shelved" and shelved.json()["shelve_reason"]
    post(client, ingester, fid, healthy(600, 660, factor=2.0))  # hidden while shelved
    assert client.get("/v1/alarms", headers=reader, params={"state": "unacknowledged"}).json() \
        == []
    back = client.post(f"/v1/alarms/{fid}/{rule}/unshelve", headers=admin)
    assert back.json()["state"] == "unacknowledged"  # still active: annunciated again
    oos = client.post(f"/v1/alarms/{fid}/{rule}/out-of-service", headers=admin,
                      json={"reason": "maintenance"})
    assert oos.json()["state"] == "out_of_service"
    assert client.post(f"/v1/alarms/{fid}/{rule}/acknowledge", headers=operator).status_code \
        == 409
    assert [e for e, _ in journal(client, reader, rule)] == [
        "shelved", "condition_changed_hidden", "unshelved", "out_of_service"]


def test_kpis_count_activations_and_chattering(client: TestClient, reader: dict[str, str],
                                               ingester: dict[str, str],
                                               calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    rows: list[tuple[float, str, float]] = []
    for cycle in range(4):  # torque crosses the high limit 4 times within a minute
        t = 600 + cycle * 12
        rows += [(t + s, "screw_torque_nm", 1900.0) for s in range(0, 4)]
        rows += [(t + 4 + s, "screw_torque_nm", 500.0) for s in range(0, 8)]
    rows += [(600 + s, "reactor_pressure_pa", P) for s in range(0, 48)]
    post(client, ingester, fid, rows)
    kpis = client.get("/v1/alarms/kpis", headers=reader, params={
        "start": iso(0), "end": iso(3600)}).json()  # six 10-minute intervals
    top = {(t["rule"]): t for t in kpis["top"]}
    assert top["seizure_torque_high"]["activations"] == 4
    assert top["seizure_torque_high"]["chattering"] is True
    assert kpis["alarms_per_10_min"] == pytest.approx(kpis["activations"] / 6)


def test_auto_calibration_learns_from_the_first_healthy_minutes(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        ingester: dict[str, str], feeder: dict[str, Any]) -> None:
    """bands.auto_calibrate_s: the engine calibrates once, in the readings' own time, from the
    first minutes; the calibration holds from the reading that completed the window."""
    fid = feeder["id"]
    client.patch(f"/v1/feeders/{fid}", headers=admin, json={"bands": {"auto_calibrate_s": 120}})
    post(client, ingester, fid, healthy(0, 60))
    assert client.get(f"/v1/feeders/{fid}/calibration", headers=reader).status_code == 404
    post(client, ingester, fid, healthy(60, 200))
    cal = client.get(f"/v1/feeders/{fid}/calibration", headers=reader).json()
    assert cal["k"] == pytest.approx(K, rel=5e-3) and cal["accepted_by"].startswith("auto")
    start, end = (datetime.fromisoformat(cal[k]) for k in ("start", "end"))
    first = datetime.fromisoformat(iso(0))
    assert end - start == timedelta(seconds=120) and cal["effective"] == cal["end"]
    assert start <= first < start + timedelta(seconds=10)  # 10 s buckets on the epoch's grid
