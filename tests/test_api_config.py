"""Feedstocks and feeders through the REST API (both engines): CRUD, history, bad input."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

from conftest import DEMO_GEOMETRY_JSON, DRIVE_JSON, FEEDSTOCK_JSON


def test_feedstock_crud(client: TestClient, admin: dict[str, str], reader: dict[str, str]) -> None:
    made = client.post("/v1/feedstocks", json=FEEDSTOCK_JSON, headers=admin)
    assert made.status_code == 201
    fid = made.json()["id"]
    assert client.get(f"/v1/feedstocks/{fid}", headers=reader).json()["name"] == "corn stover"
    changed = client.patch(f"/v1/feedstocks/{fid}", json={"internal_friction_angle_deg": 60.0},
                           headers=admin)
    assert changed.json()["internal_friction_angle_deg"] == 60.0
    assert changed.json()["wall_friction_angle_deg"] == 21.8
    assert [f["id"] for f in client.get("/v1/feedstocks", headers=reader).json()] == [fid]
    assert client.delete(f"/v1/feedstocks/{fid}", headers=admin).status_code == 204
    assert client.get(f"/v1/feedstocks/{fid}", headers=reader).status_code == 404


def test_duplicate_names_conflict(client: TestClient, admin: dict[str, str]) -> None:
    assert client.post("/v1/feedstocks", json=FEEDSTOCK_JSON, headers=admin).status_code == 201
    again = client.post("/v1/feedstocks", json=FEEDSTOCK_JSON, headers=admin)
    assert again.status_code == 409 and "already exists" in again.json()["detail"]


def problems(response: Any) -> list[tuple[str, str]]:
    return [(p["field"], p["reason"]) for p in response.json()["detail"]]


def test_physically_invalid_feedstock_names_the_field(client: TestClient,
                                                      admin: dict[str, str]) -> None:
    bad = client.post("/v1/feedstocks", json={**FEEDSTOCK_JSON, "internal_friction_angle_deg": 95},
                      headers=admin)
    assert bad.status_code == 422
    assert problems(bad)[0][0] == "body.internal_friction_angle_deg"
    nan = client.post("/v1/feedstocks", headers={**admin, "content-type": "application/json"},
                      content=b'{"name": "x", "wall_friction_angle_deg": NaN, '
                              b'"internal_friction_angle_deg": 50}')
    assert nan.status_code == 422 and problems(nan)[0][0] == "body.wall_friction_angle_deg"


def test_feeder_crud_and_feedstock_history(client: TestClient, admin: dict[str, str],
                                           reader: dict[str, str],
                                           feeder: dict[str, Any]) -> None:
    fid = feeder["id"]
    assert feeder["rated_screw_torque_nm"] == 95.0 * 25.0 * 0.92
    second = client.post("/v1/feedstocks", json={**FEEDSTOCK_JSON, "name": "wheat straw",
                                                 "internal_friction_angle_deg": 40.0},
                         headers=admin).json()
    moved = client.post(f"/v1/feeders/{fid}/feedstock",
                        json={"feedstock_id": second["id"], "note": "silo 2"}, headers=admin)
    assert moved.status_code == 201
    assert client.get(f"/v1/feeders/{fid}", headers=reader).json()["feedstock_id"] == second["id"]
    history = client.get(f"/v1/feeders/{fid}/feedstock/history", headers=reader).json()
    assert [h["feedstock_id"] for h in history] == [feeder["feedstock_id"], second["id"]]
    renamed = client.patch(f"/v1/feeders/{fid}", json={"name": "feeder B",
                                                       "trailing_flight": False}, headers=admin)
    assert renamed.json()["name"] == "feeder B" and renamed.json()["trailing_flight"] is False
    in_use = client.delete(f"/v1/feedstocks/{second['id']}", headers=admin)
    assert in_use.status_code == 409
    assert client.delete(f"/v1/feeders/{fid}", headers=admin).status_code == 204
    assert client.get(f"/v1/feeders/{fid}", headers=reader).status_code == 404


def test_invalid_geometry_is_a_422_with_the_field_path(client: TestClient,
                                                       admin: dict[str, str]) -> None:
    nodes = [dict(n) for n in DEMO_GEOMETRY_JSON["nodes"]]
    nodes[2]["x_m"] = 0.1
    body = {"name": "bad", "geometry": {**DEMO_GEOMETRY_JSON, "nodes": nodes},
            "drive": DRIVE_JSON}
    bad = client.post("/v1/feeders", json=body, headers=admin)
    assert bad.status_code == 422
    assert problems(bad)[0][0] == "body.geometry.nodes[2].x_m"
    no_drive = client.post("/v1/feeders", json={**body, "drive": {**DRIVE_JSON,
                                                                  "drive_efficiency": 1.5}},
                           headers=admin)
    assert problems(no_drive)[0][0] == "body.drive.drive_efficiency"


def test_unknown_ids_are_404(client: TestClient, admin: dict[str, str],
                             feeder: dict[str, Any]) -> None:
    assert client.get("/v1/feeders/999", headers=admin).status_code == 404
    r = client.post(f"/v1/feeders/{feeder['id']}/feedstock", json={"feedstock_id": 999},
                    headers=admin)
    assert r.status_code == 404 and "feedstock 999" in r.json()["detail"]


def test_feeder_adapters_are_validated_and_run_with_counters_in_status(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any]) -> None:
    """A feeder's CAN adapter config is checked on PATCH (field path on error); serve's
    adapters appear in the feeder status with their counters."""
    import can

    from adapters.sim_can import demo_can_config
    from service.runtime import start_feeder_adapters

    config = {k: v for k, v in demo_can_config(feeder["id"], "virtual", "status-test").items()
              if k != "feeder_id"}
    bad = client.patch(f"/v1/feeders/{feeder['id']}", headers=admin, json={
        "adapters": [{"type": "can", "config": {**config, "signals": {}}}]})
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == \
        "body.adapters[0].config.signals"
    ok = client.patch(f"/v1/feeders/{feeder['id']}", headers=admin,
                      json={"adapters": [{"type": "can", "config": config}]})
    assert ok.status_code == 200 and ok.json()["adapters"][0]["type"] == "can"
    state = client.app.state.plugwatch  # type: ignore[attr-defined]
    (adapter,) = start_feeder_adapters(state)
    adapter.open()
    with can.Bus(interface="virtual", channel="status-test") as bus:
        bus.send(can.Message(arbitration_id=0x7FF, data=b"\x00"))  # an unknown frame
        adapter.receive(0.5)
    adapter.close()
    status = client.get(f"/v1/feeders/{feeder['id']}/status", headers=admin).json()
    (shown,) = status["adapters"]
    assert shown["name"] == "can" and sum(shown["counters"].values()) >= 1
