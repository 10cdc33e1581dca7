"""API keys: 401 without a key, 403 with the wrong scope, hashed at rest, health open; the
lifecycle (list, revoke at once, expiry, last use) through the admin API and the CLI; the
operate scope."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text, update

from alarm_fixtures import healthy, post
from conftest import FEEDSTOCK_JSON, make_key
from served import run_cli
from service.db import make_engine
from service.settings import Settings
from service.tables import ApiKeyRow


def test_health_checks_answer_without_a_key(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "alive"}
    assert client.get("/readyz").json() == {"status": "ready"}


@pytest.mark.parametrize("path", ["/v1/feeders", "/v1/feedstocks", "/metrics",
                                  "/v1/feeders/1/status"])
def test_no_key_or_a_bad_key_is_401(client: TestClient, path: str) -> None:
    assert client.get(path).status_code == 401
    assert client.get(path, headers={"Authorization": "Bearer pw_nope_nope"}).status_code == 401
    assert client.get(path, headers={"X-API-Key": "garbage"}).status_code == 401
    good = make_key(client.app.state.plugwatch.settings, "admin")  # type: ignore[attr-defined]
    assert client.get(path, headers={"X-API-Key": good["Authorization"][7:]}).status_code == 401


def test_scopes(client: TestClient, settings: Any, feeder: dict[str, Any]) -> None:
    read, ingest, admin = (make_key(settings, s) for s in ("read", "ingest", "admin"))
    reading = {"readings": [{"feeder_id": feeder["id"], "time": "2026-12-01T08:00:00Z",
                             "channel": "screw_torque_nm", "value": 1.0}]}
    assert client.get("/v1/feeders", headers=read).status_code == 200
    assert client.get("/v1/feeders", headers=ingest).status_code == 403
    assert client.post("/v1/readings", json=reading, headers=read).status_code == 403
    assert client.post("/v1/readings", json=reading, headers=ingest).status_code == 200
    assert client.post("/v1/feedstocks", json=FEEDSTOCK_JSON, headers=read).status_code == 403
    assert client.post("/v1/feedstocks", json={**FEEDSTOCK_JSON, "name": "n"},
                       headers=admin).status_code == 201
    assert client.get("/metrics", headers=read).status_code == 200


def test_keys_are_stored_hashed(settings: Any) -> None:
    key = make_key(settings, "read")["Authorization"].removeprefix("Bearer ")
    engine = make_engine(settings.resolved_database_url)
    with engine.connect() as conn:
        stored = conn.execute(text("SELECT prefix, key_hash FROM api_keys")).all()
    engine.dispose()
    assert all(key not in (prefix, digest) for prefix, digest in stored)
    assert all(len(digest) == 64 for _, digest in stored)


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def test_keys_through_the_admin_api(client: TestClient, admin: dict[str, str],
                                    reader: dict[str, str]) -> None:
    """Create (the secret once), list (prefix, name, scopes, created, last used; never a
    secret), revoke: the very next request with the key is refused."""
    assert client.get("/v1/keys", headers=reader).status_code == 403
    made = client.post("/v1/keys", headers=admin, json={"name": "dashboard", "scopes": ["read"]})
    assert made.status_code == 201, made.text
    key, body = made.json()["key"], made.json()
    assert key.startswith(f"pw_{body['prefix']}_") and body["scopes"] == ["read"]
    assert body["last_used_at"] is None and body["active"] and body["expires_at"] is None
    assert client.get("/v1/feeders", headers=bearer(key)).status_code == 200
    listed = client.get("/v1/keys", headers=admin).json()
    mine = next(k for k in listed if k["id"] == body["id"])
    assert set(mine) == {"id", "prefix", "name", "scopes", "created_at", "last_used_at",
                         "expires_at", "revoked_at", "active"}
    assert key not in json.dumps(listed) and mine["name"] == "dashboard"
    assert datetime.fromisoformat(mine["last_used_at"]) >= datetime.fromisoformat(
        mine["created_at"]).replace(second=0, microsecond=0)
    revoked = client.post(f"/v1/keys/{body['id']}/revoke", headers=admin)
    assert revoked.status_code == 200 and not revoked.json()["active"]
    refused = client.get("/v1/feeders", headers=bearer(key))  # not cached: refused at once
    assert refused.status_code == 401 and "revoked" in refused.json()["detail"]
    again = client.post(f"/v1/keys/{body['id']}/revoke", headers=admin).json()
    assert again["revoked_at"] == revoked.json()["revoked_at"]
    assert client.post("/v1/keys/999/revoke", headers=admin).status_code == 404


def test_keys_expire(client: TestClient, admin: dict[str, str], settings: Settings) -> None:
    soon = (datetime.now(UTC) + timedelta(hours=1)).isoformat()
    made = client.post("/v1/keys", headers=admin, json={"name": "contractor",
                                                         "scopes": ["read"], "expires_at": soon})
    key = made.json()["key"]
    assert client.get("/v1/feeders", headers=bearer(key)).status_code == 200
    engine = make_engine(settings.resolved_database_url)
    with engine.begin() as conn:  # an hour passes
        conn.execute(update(ApiKeyRow).where(ApiKeyRow.id == made.json()["id"])
                     .values(expires_us=ApiKeyRow.created_us))
    engine.dispose()
    refused = client.get("/v1/feeders", headers=bearer(key))
    assert refused.status_code == 401 and "expired" in refused.json()["detail"]
    past = client.post("/v1/keys", headers=admin, json={
        "name": "x", "scopes": ["read"], "expires_at": "2020-01-01T00:00:00Z"})
    assert past.status_code == 422 and past.json()["detail"][0]["field"] == "body.expires_at"


def test_keys_through_the_cli(client: TestClient, settings: Settings) -> None:
    def plugwatch(*args: str) -> tuple[int, str, str]:
        return run_cli(["keys", *args], database_url=settings.resolved_database_url)

    code, key, _ = plugwatch("create", "--scope", "operate", "--name", "control room",
                             "--expires-in-days", "30")
    key, prefix = key.strip(), key.split("_")[1]
    assert code == 0 and client.get("/v1/alarms", headers=bearer(key)).status_code == 200
    listed = json.loads(plugwatch("list", "--json")[1])
    (row,) = [k for k in listed if k["prefix"] == prefix]
    assert row["scopes"] == ["operate"] and row["name"] == "control room" and row["active"]
    expires = datetime.fromisoformat(row["expires_at"]) - datetime.fromisoformat(
        row["created_at"])
    assert abs(expires - timedelta(days=30)) < timedelta(minutes=1)
    table = plugwatch("list")[1]
    assert prefix in table and "control room" in table and key not in table
    assert plugwatch("revoke", prefix)[0] == 0
    assert client.get("/v1/alarms", headers=bearer(key)).status_code == 401
    code, _, err = plugwatch("revoke", "nosuchkey")
    assert code == 2 and err == "plugwatch: error: API key nosuchkey not found\n"
    assert plugwatch("create", "--scope", "read", "--expires-in-days", "-1")[0] == 2


def test_operate_scope_acknowledges_and_shelves_a_read_key_does_not(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        operator: dict[str, str], ingester: dict[str, str], calibrated: dict[str, Any],
        settings: Settings) -> None:
    fid, rule = calibrated["id"], "seizure_torque_above_model"
    post(client, ingester, fid, healthy(600, 660, factor=2.0))  # beyond the provisional band
    url = f"/v1/alarms/{fid}/{rule}"
    shelve = {"reason": "sensor swap", "duration_s": 60}
    assert client.post(f"{url}/acknowledge", headers=reader).status_code == 403
    assert client.post(f"{url}/shelve", headers=reader, json=shelve).status_code == 403
    ack = client.post(f"{url}/acknowledge", headers=operator, json={"comment": "on it"})
    assert ack.status_code == 200 and ack.json()["state"] == "acknowledged"
    assert client.post(f"{url}/shelve", headers=operator, json=shelve).status_code == 200
    assert client.post(f"{url}/unshelve", headers=operator).status_code == 200
    assert client.post(f"{url}/out-of-service", headers=operator).status_code == 403
    assert client.post(f"/v1/feeders/{fid}/calibration", headers=operator).status_code == 403
    assert client.post("/v1/feedstocks", headers=operator, json=FEEDSTOCK_JSON).status_code \
        == 403
    assert client.get("/v1/alarms", headers=operator).status_code == 200
    engine = make_engine(settings.resolved_database_url)
    with engine.connect() as conn:
        key_id = conn.execute(text("SELECT id FROM api_keys WHERE scopes = 'operate'")).scalar()
    engine.dispose()
    entries = client.get("/v1/alarms/journal", headers=reader, params={
        "rule": rule, "start": "2000-01-01T00:00:00Z"}).json()
    acted = [(e["event"], e["actor"]) for e in entries if e["actor"] != "engine"]
    assert acted == [(event, f"key:test#{key_id}")
                     for event in ("acknowledged", "comment", "shelved", "unshelved")]
