"""Every operation of the OpenAPI document × every kind of caller, on both engines.

The scope each operation needs is written out here, independently of the code: an operation
this table does not know fails the test, so a new route must be classified. A caller without a
usable key (none, an unknown one, a revoked one, an expired one) gets 401; a key without the
scope gets 403; a key with it gets neither. Operations with a body are sent malformed JSON:
refused callers still get 401 / 403 (the key and the scope are checked before the body is
parsed), admitted ones get the 422 that says the body is not JSON.
"""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import update

from conftest import make_key
from core.clock import now_us
from service.db import make_engine, session_factory
from service.settings import Settings
from service.tables import ApiKeyRow

SCOPES: dict[tuple[str, str], str | None] = {
    ("GET", "/healthz"): None,
    ("GET", "/readyz"): None,
    ("GET", "/metrics"): "read",
    ("GET", "/v1/feedstocks"): "read",
    ("POST", "/v1/feedstocks"): "admin",
    ("GET", "/v1/feedstocks/{feedstock_id}"): "read",
    ("PATCH", "/v1/feedstocks/{feedstock_id}"): "admin",
    ("DELETE", "/v1/feedstocks/{feedstock_id}"): "admin",
    ("GET", "/v1/feeders"): "read",
    ("POST", "/v1/feeders"): "admin",
    ("GET", "/v1/feeders/{feeder_id}"): "read",
    ("PATCH", "/v1/feeders/{feeder_id}"): "admin",
    ("DELETE", "/v1/feeders/{feeder_id}"): "admin",
    ("POST", "/v1/feeders/{feeder_id}/feedstock"): "admin",
    ("GET", "/v1/feeders/{feeder_id}/feedstock/history"): "read",
    ("POST", "/v1/readings"): "ingest",
    ("GET", "/v1/feeders/{feeder_id}/readings"): "read",
    ("GET", "/v1/feeders/{feeder_id}/readings/export"): "read",
    ("GET", "/v1/feeders/{feeder_id}/prediction"): "read",
    ("GET", "/v1/feeders/{feeder_id}/prediction/history"): "read",
    ("POST", "/v1/model/evaluate"): "read",
    ("GET", "/v1/feeders/{feeder_id}/status"): "read",
    ("GET", "/v1/alarms"): "read",
    ("GET", "/v1/alarms/journal"): "read",
    ("GET", "/v1/alarms/kpis"): "read",
    ("POST", "/v1/alarms/{feeder_id}/{rule}/acknowledge"): "operate",
    ("POST", "/v1/alarms/{feeder_id}/{rule}/shelve"): "operate",
    ("POST", "/v1/alarms/{feeder_id}/{rule}/unshelve"): "operate",
    ("POST", "/v1/alarms/{feeder_id}/{rule}/comments"): "operate",
    ("GET", "/v1/alarms/{feeder_id}/{rule}/comments"): "read",
    ("POST", "/v1/alarms/{feeder_id}/{rule}/out-of-service"): "admin",
    ("POST", "/v1/alarms/{feeder_id}/{rule}/in-service"): "admin",
    ("POST", "/v1/feeders/{feeder_id}/calibration"): "admin",
    ("GET", "/v1/feeders/{feeder_id}/calibration"): "read",
    ("GET", "/v1/feeders/{feeder_id}/band"): "read",
    ("GET", "/v1/feeders/{feeder_id}/band/history"): "read",
    ("POST", "/v1/feeders/{feeder_id}/band/{action}"): "admin",
    ("PUT", "/v1/feeders/{feeder_id}/band/override"): "admin",
    ("DELETE", "/v1/feeders/{feeder_id}/band/override"): "admin",
    ("POST", "/v1/webhooks"): "admin",
    ("GET", "/v1/webhooks"): "admin",
    ("GET", "/v1/webhooks/{webhook_id}"): "admin",
    ("PATCH", "/v1/webhooks/{webhook_id}"): "admin",
    ("DELETE", "/v1/webhooks/{webhook_id}"): "admin",
    ("GET", "/v1/webhooks/{webhook_id}/deliveries"): "admin",
    ("POST", "/v1/webhooks/deliveries/{outbox_id}/replay"): "admin",
    ("GET", "/v1/keys"): "admin",
    ("POST", "/v1/keys"): "admin",
    ("GET", "/v1/keys/{key_id}"): "admin",
    ("POST", "/v1/keys/{key_id}/revoke"): "admin",
    ("POST", "/v1/session"): None,
    ("GET", "/v1/session"): "session",
    ("DELETE", "/v1/session"): "session",
    ("GET", "/v1/overview"): "read",
    ("GET", "/v1/feeders/{feeder_id}/trend"): "read",
    ("GET", "/v1/events"): "read",
}
"""The scope each operation needs (None: open to anyone; session: the session cookie itself,
which no bearer caller has, tests/test_sessions.py)"""
GRANTED = {"read": {"read"}, "operate": {"read", "operate"}, "ingest": {"ingest"},
           "admin": {"read", "operate", "ingest", "admin"}}
"""What each kind of key may do (docs/security.md)"""
UNUSABLE = ("none", "bad", "revoked", "expired")


def callers(settings: Settings) -> dict[str, dict[str, str]]:
    """Headers of every kind of caller; the revoked and expired keys worked before."""
    made = {kind: make_key(settings, kind) for kind in GRANTED}
    revoked, expired = make_key(settings, "admin"), make_key(settings, "admin")
    engine = make_engine(settings.resolved_database_url)
    with session_factory(engine)() as session:
        rows = session.query(ApiKeyRow).order_by(ApiKeyRow.id).all()
        session.execute(update(ApiKeyRow).where(ApiKeyRow.id == rows[-2].id)
                        .values(revoked_us=now_us()))
        session.execute(update(ApiKeyRow).where(ApiKeyRow.id == rows[-1].id)
                        .values(expires_us=now_us() - 1))
        session.commit()
    engine.dispose()
    return {"none": {}, "bad": {"Authorization": "Bearer pw_0123456789ab_" + "x" * 43},
            "revoked": revoked, "expired": expired, **made}


def request(client: TestClient, method: str, path: str, headers: dict[str, str],
            has_body: bool) -> Any:
    url = path.replace("{rule}", "seizure_torque_high")
    for name in ("feedstock_id", "feeder_id", "webhook_id", "outbox_id", "key_id"):
        url = url.replace("{" + name + "}", str(2**31 - 1))  # nothing there: nothing changes
    if url == "/v1/events":
        url += "?duration_s=0.01"  # an event stream lasts until told otherwise
    if has_body:
        return client.request(method, url, content=b'{"not json',
                              headers={**headers, "content-type": "application/json"})
    return client.request(method, url, headers=headers)


def test_every_operation_for_every_caller(client: TestClient, settings: Settings) -> None:
    doc = client.get("/openapi.json").json()
    operations = {(method.upper(), path): op for path, item in doc["paths"].items()
                  for method, op in item.items()}
    assert set(operations) == set(SCOPES), "classify the new operations in SCOPES"
    assert doc["components"]["securitySchemes"]["apiKey"] == {
        "type": "http", "scheme": "bearer", "description": doc["components"][
            "securitySchemes"]["apiKey"]["description"]}
    kinds = callers(settings)
    wrong = []
    for (method, path), op in sorted(operations.items()):
        scope = SCOPES[(method, path)]
        security = {None: [{}], "session": [{"session": []}]}.get(scope, [{"apiKey": [scope]}])
        assert op.get("security", [{}]) == security, path
        has_body = "requestBody" in op
        for kind, headers in kinds.items():
            status = request(client, method, path, headers, has_body).status_code
            if scope is None:
                expected = "open (422: malformed body)" if has_body else "open"
                ok = status == 422 if has_body else status in (200, 503)
            elif kind in UNUSABLE or scope == "session":
                expected, ok = "401", status == 401
            elif scope in GRANTED[kind]:
                expected = "422 (malformed body)" if has_body else "not 401/403, not 5xx"
                ok = status == 422 if has_body else status not in (401, 403) and status < 500
            else:
                expected, ok = "403", status == 403
            if not ok:
                wrong.append(f"{method} {path} as {kind}: {status}, expected {expected}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("presented", ["pw_", "pw_0123456789ab_\x00", "Bearer", "pw_" + "a" * 5000,
                                       "pw_0123456789AB_" + "x" * 43, "\u00e9" * 10])
def test_malformed_keys_are_401(client: TestClient, presented: str) -> None:
    r = client.get("/v1/feeders", headers={"Authorization": f"Bearer {presented}".encode()})
    assert r.status_code == 401 and r.json() == {"detail": "invalid API key"}
