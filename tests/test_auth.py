"""API keys: 401 without a key, 403 with the wrong scope, hashed at rest, health open."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from conftest import FEEDSTOCK_JSON, make_key
from service.db import make_engine


def test_health_checks_answer_without_a_key(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "alive"}
    assert client.get("/readyz").json() == {"status": "ready"}


@pytest.mark.parametrize("path", ["/v1/feeders", "/v1/feedstocks", "/metrics",
                                  "/v1/feeders/1/status"])
def test_no_key_or_a_bad_key_is_401(client: TestClient, path: str) -> None:
    assert client.get(path).status_code == 401
    assert client.get(path, headers={"Authorization": "Bearer pw_nope_nope"}).status_code == 401
    assert client.get(path, headers={"X-API-Key": "garbage"}).status_code == 401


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
