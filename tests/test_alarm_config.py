"""Configuration that cannot break ingest, on both engines: a feeder's ``bands``, its adapters
and webhook filters are checked on create and update, every problem a 422 ``{field, reason}``
naming the dotted path; what is accepted is what the rules then use."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from adapters.sim_can import demo_can_config
from alarm_fixtures import healthy, post


def fields(response: Any) -> dict[str, str]:
    assert response.status_code == 422, response.text
    return {item["field"]: item["reason"] for item in response.json()["detail"]}


def feeder_body(feeder: dict[str, Any], name: str, **extra: Any) -> dict[str, Any]:
    body = {k: feeder[k] for k in ("geometry", "drive", "feedstock_id", "max_plug_pressure_pa")}
    return {**body, "name": name, **extra}


BAD_BANDS: list[tuple[dict[str, Any], dict[str, str]]] = [
    ({"rules": {"seizure_torque_high": {"limit": "0.8"}}},
     {"body.bands.rules.seizure_torque_high.limit": "input should be a valid number; got '0.8'"}),
    ({"rules": {"seizure_torque_above_modle": {"on_delay_s": 5}}},
     {"body.bands.rules.seizure_torque_above_modle": "unknown rule; known: seizure_torque_high"}),
    ({"rules": {"seizure_torque_high": {"limt": 0.8}}},
     {"body.bands.rules.seizure_torque_high.limt": "unknown field; known: priority, on_delay_s"}),
    ({"auto_calibrate": 120}, {"body.bands.auto_calibrate": "unknown setting; known: rules"}),
    ({"rules": {"seizure_torque_high": {"limit": 9.0}}},
     {"body.bands.rules.seizure_torque_high.limit": "must be between 0.01 and 4 (fraction of "
      "the drive's rated screw torque [-]); got 9"}),
    ({"rules": {"blowback_blown_plug": {"on_delay_s": -1, "priority": "urgent"}}},
     {"body.bands.rules.blowback_blown_plug.on_delay_s": "input should be greater than or "
      "equal to 0", "body.bands.rules.blowback_blown_plug.priority": "input should be"}),
]


@pytest.mark.parametrize(("bands", "expected"), BAD_BANDS)
def test_bad_bands_are_refused_on_create_and_update(client: TestClient, admin: dict[str, str],
                                                    feeder: dict[str, Any],
                                                    bands: dict[str, Any],
                                                    expected: dict[str, str]) -> None:
    created = client.post("/v1/feeders", headers=admin,
                          json=feeder_body(feeder, "bad bands", bands=bands))
    updated = client.patch(f"/v1/feeders/{feeder['id']}", headers=admin, json={"bands": bands})
    for response in (created, updated):
        got = fields(response)
        assert set(got) == set(expected)
        for field, reason in expected.items():
            assert got[field].startswith(reason), (field, got[field])
    assert client.get("/v1/feeders", headers=admin).json()[-1]["name"] == "feeder A"
    assert client.get(f"/v1/feeders/{feeder['id']}", headers=admin).json()["bands"] is None


def test_accepted_bands_are_normalised_and_drive_the_rules(client: TestClient,
                                                           admin: dict[str, str],
                                                           reader: dict[str, str],
                                                           ingester: dict[str, str],
                                                           feeder: dict[str, Any]) -> None:
    """A lowered torque-high limit set through ``bands`` is what the rule then judges by, and
    readings keep being stored."""
    bands = {"rules": {"seizure_torque_high": {"limit": 0.1, "on_delay_s": 0}},
             "auto_calibrate_s": 120}
    patched = client.patch(f"/v1/feeders/{feeder['id']}", headers=admin, json={"bands": bands})
    assert patched.status_code == 200, patched.text
    assert patched.json()["bands"] == {
        "rules": {"seizure_torque_high": {"limit": 0.1, "on_delay_s": 0.0}},
        "auto_calibrate_s": 120.0}
    post(client, ingester, feeder["id"], healthy(0, 30, factor=3.0))  # 3 × 101 N·m > 0.1 rated
    active = client.get("/v1/alarms", headers=reader).json()
    assert [a["rule"] for a in active] == ["seizure_torque_high"]
    assert active[0]["limit"] == pytest.approx(0.1 * feeder["rated_screw_torque_nm"])


def test_adapter_configuration_errors_name_the_dotted_path(client: TestClient,
                                                          admin: dict[str, str],
                                                          feeder: dict[str, Any]) -> None:
    config = {k: v for k, v in demo_can_config(feeder["id"]).items() if k != "feeder_id"}
    key = next(iter(config["signals"]))
    wrong = {**config, "signals": {**config["signals"],
                                   key: {**config["signals"][key], "channel": "torque"}}}
    bad = {"adapters": [{"type": "can", "config": config}, {"type": "can", "config": wrong}]}
    for response in (client.patch(f"/v1/feeders/{feeder['id']}", headers=admin, json=bad),
                     client.post("/v1/feeders", headers=admin,
                                 json=feeder_body(feeder, "bad adapters", **bad))):
        got = fields(response)
        assert list(got) == [f"body.adapters[1].config.signals.{key}.channel"]
        assert "unknown channel 'torque'" in got[f"body.adapters[1].config.signals.{key}.channel"]
    unknown = client.patch(f"/v1/feeders/{feeder['id']}", headers=admin, json={
        "adapters": [{"type": "modbus", "config": {}}]})
    assert list(fields(unknown)) == ["body.adapters[0].type"]


def test_webhook_filters_refuse_unknown_rules_priorities_and_bad_ids(
        client: TestClient, admin: dict[str, str], feeder: dict[str, Any]) -> None:
    url = "http://127.0.0.1:9/hook"
    bad = {"feeder_ids": [feeder["id"], 0], "priorities": ["urgent"],
           "rules": ["seizure_torque_high", "seizure_torque_above_modle"]}
    made = client.post("/v1/webhooks", headers=admin, json={"url": url, "filters": bad})
    got = fields(made)
    assert set(got) == {"body.filters.rules[1]", "body.filters.priorities[0]",
                        "body.filters.feeder_ids[1]"}
    assert got["body.filters.rules[1]"].startswith(
        "unknown rule 'seizure_torque_above_modle'; known: seizure_torque_high")
    good = client.post("/v1/webhooks", headers=admin, json={
        "url": url, "filters": {"feeder_ids": [feeder["id"]], "rules": ["seizure_torque_high"]}})
    assert good.status_code == 201, good.text
    hook = good.json()["id"]
    for filters, field in (({"rules": ["nope"]}, "body.filters.rules[0]"),
                           ({"transitions": ["exploded"]}, "body.filters.transitions[0]"),
                           ({"feeder_ids": [2**31]}, "body.filters.feeder_ids[0]")):
        patched = client.patch(f"/v1/webhooks/{hook}", headers=admin, json={"filters": filters})
        assert list(fields(patched)) == [field]
    assert client.get(f"/v1/webhooks/{hook}", headers=admin).json()["filters"]["rules"] == [
        "seizure_torque_high"]
