"""Every bad request is a 4xx naming the field, on both engines: ids past the column's range,
times no datetime arithmetic can take, absurd bucket widths, NUL characters, oversized bodies
sent chunked, unknown query parameters; and the OpenAPI document says what the service answers.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.runtime import build_runtime
from service.settings import Settings

TOO_BIG_IDS = ("2147483648", "9223372036854775808", "0", "-1")


def test_every_path_id_is_bounded(client: TestClient, admin: dict[str, str]) -> None:
    """Every integer path parameter of the document, past PostgreSQL's integer or SQLite's
    int64 (which used to be 500s): 422 naming the parameter."""
    doc = client.get("/openapi.json").json()
    checked = 0
    for path, item in doc["paths"].items():
        for method, op in item.items():
            ids = [p["name"] for p in op.get("parameters", [])
                   if p["in"] == "path" and p["schema"].get("type") == "integer"]
            for name in ids:
                assert (p := next(p for p in op["parameters"] if p["name"] == name))[
                    "schema"]["maximum"] == 2**31 - 1, (path, p)
                for bad in TOO_BIG_IDS:
                    url = path.replace("{rule}", "seizure_torque_high")
                    url = url.replace("{" + name + "}", bad)
                    for other in ids:
                        url = url.replace("{" + other + "}", "1")
                    r = client.request(method.upper(), url, headers=admin, json={})
                    assert r.status_code == 422, (method, url, r.status_code, r.text)
                    assert {d["field"] for d in r.json()["detail"]} >= {f"path.{name}"}
                    checked += 1
    assert checked >= 4 * 25


@pytest.mark.parametrize("url", [
    "/v1/feeders/1/readings?channel=screw_torque_nm&end=0001-01-01T00:00:00Z",
    "/v1/feeders/1/readings?channel=screw_torque_nm&start=9999-12-31T23:59:59Z",
    "/v1/feeders/1/prediction/history?end=0001-01-01T00:00:00Z",
    "/v1/feeders/1/prediction?at=0001-01-01T00:00:00Z",
    "/v1/alarms/journal?end=0001-01-01T00:00:00Z",
    "/v1/alarms/kpis?end=0001-01-01T00:00:00Z",
    "/v1/alarms/kpis?start=9999-12-31T23:59:59-12:00",
])
def test_far_past_and_far_future_times_are_422(client: TestClient, reader: dict[str, str],
                                               feeder: dict[str, Any], url: str) -> None:
    r = client.get(url, headers=reader)
    assert r.status_code == 422, r.text
    (problem,) = r.json()["detail"]
    name = url.split("?")[1].split("&")[-1].split("=")[0]
    assert problem == {"field": f"query.{name}",
                       "reason": "must lie between 1970-01-01 and 9999-01-01"}


@pytest.mark.parametrize(("bucket", "reason"), [
    ("99999999999999999999999d", "is not a positive duration"),
    ("9" * 400, "is not a positive duration"),
    ("400d", "must lie between 1ms and 366d"),
    ("0.0001ms", "must lie between 1ms and 366d"),
    ("1ms", "into more than 100,000 buckets"),
])
def test_absurd_buckets_are_422(client: TestClient, reader: dict[str, str],
                                feeder: dict[str, Any], bucket: str, reason: str) -> None:
    r = client.get(f"/v1/feeders/{feeder['id']}/readings", headers=reader,
                   params={"channel": "screw_torque_nm", "bucket": bucket})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["field"] == "query.bucket"
    assert reason in r.json()["detail"][0]["reason"]
    history = client.get(f"/v1/feeders/{feeder['id']}/prediction/history", headers=reader,
                         params={"bucket": bucket})
    assert history.status_code == 422 and history.json()["detail"][0]["field"] == "query.bucket"


@pytest.mark.parametrize(("url", "field"), [
    ("/v1/alarms?priority=hi%00gh", "query.priority"),
    ("/v1/alarms?state=a%00", "query.state"),
    ("/v1/alarms/journal?rule=seizure%00", "query.rule"),
    ("/v1/feeders/1/readings?channel=screw%00torque_nm", "query.channel"),
])
def test_nul_in_a_query_is_422(client: TestClient, reader: dict[str, str], url: str,
                               field: str) -> None:
    r = client.get(url, headers=reader)
    assert r.status_code == 422 and r.json()["detail"] == [
        {"field": field, "reason": "must not contain NUL (U+0000) characters"}]


def test_nul_in_a_path_or_a_body_is_422(client: TestClient, admin: dict[str, str],
                                        operator: dict[str, str], feeder: dict[str, Any]) -> None:
    r = client.post(f"/v1/alarms/{feeder['id']}/seizure%00/acknowledge", headers=operator)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "path"
    body = {"name": "stover\x00", "wall_friction_angle_deg": 21.8,
            "internal_friction_angle_deg": 50.0}
    r = client.post("/v1/feedstocks", headers=admin, json=body)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "body.name"
    r = client.post("/v1/keys", headers=admin, json={"name": "a\x00", "scopes": ["read"]})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "body.name"
    r = client.post(f"/v1/feeders/{feeder['id']}/feedstock", headers=admin,
                    json={"feedstock_id": feeder["feedstock_id"], "note": "\x00"})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "body.note"


def test_a_far_time_in_a_body_is_422(client: TestClient, admin: dict[str, str],
                                     feeder: dict[str, Any]) -> None:
    for at in ("0001-01-01T00:00:00Z", "9999-12-31T23:59:59Z"):
        r = client.post(f"/v1/feeders/{feeder['id']}/feedstock", headers=admin,
                        json={"feedstock_id": feeder["feedstock_id"], "at": at})
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "body.at"
        r = client.post(f"/v1/feeders/{feeder['id']}/calibration", headers=admin,
                        json={"end": at})
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "body.end"


def chunks(total: int, size: int = 1 << 20) -> Iterator[bytes]:
    yield b'{"readings": ['
    sent = 14
    while sent < total:
        yield b" " * size
        sent += size


def test_a_chunked_body_over_the_limit_is_413(client: TestClient,
                                              ingester: dict[str, str]) -> None:
    """No Content-Length, 20 MiB: refused as soon as it passes the limit, like a declared one."""
    r = client.post("/v1/readings", content=chunks(20 << 20),
                    headers={**ingester, "content-type": "application/json"})
    assert "content-length" not in r.request.headers
    assert r.status_code == 413, r.text
    assert r.json() == {"detail": [{"field": "body",
                                    "reason": f"request body exceeds {4 * 1024 * 1024} bytes"}]}
    small = client.post("/v1/readings", content=iter([b'{"readings": ', b"[]}"]),
                        headers={**ingester, "content-type": "application/json"})
    assert small.status_code == 422  # under the limit, a chunked body is read whole


def test_the_key_is_checked_before_the_body_is_parsed(client: TestClient,
                                                      reader: dict[str, str]) -> None:
    """Malformed JSON without a key (or with a key lacking the scope): 401 / 403, not the 422
    that parsing it would give."""
    broken = {"content-type": "application/json"}
    assert client.post("/v1/readings", content=b'{"readings": [', headers=broken).status_code \
        == 401
    assert client.post("/v1/readings", content=b'{"readings": [',
                       headers={**broken, **reader}).status_code == 403


def test_unknown_query_parameters_and_numeric_times_are_422(client: TestClient,
                                                            reader: dict[str, str],
                                                            feeder: dict[str, Any]) -> None:
    r = client.get(f"/v1/feeders/{feeder['id']}/readings", headers=reader,
                   params={"channel": "screw_torque_nm", "strat": "2026-12-01T00:00:00Z"})
    assert r.status_code == 422
    (problem,) = r.json()["detail"]
    assert problem["field"] == "query.strat" and "bucket, channel, end, limit, start" in \
        problem["reason"]
    r = client.get("/v1/alarms/kpis", headers=reader, params={"start": "0"})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "query.start"
    assert client.get("/healthz", params={"probe": "1"}).status_code == 200


@pytest.fixture
def document(settings: Settings) -> Iterator[dict[str, Any]]:
    runtime = build_runtime(settings)
    yield create_app(runtime).openapi()
    runtime.close()


def test_the_document_describes_the_errors_as_sent(document: dict[str, Any]) -> None:
    schemas = document["components"]["schemas"]
    assert "HTTPValidationError" not in schemas and "ValidationError" not in schemas
    item = schemas["ErrorItem"]
    assert set(item["properties"]) == {"field", "reason", "index"}
    assert item["required"] == ["field", "reason"]
    for path, methods in document["paths"].items():
        for method, op in methods.items():
            responses = op["responses"]
            where = f"{method.upper()} {path}"
            if path.startswith("/v1/"):
                assert _schema(responses["422"]) == "ProblemsPublic", where
                # signing in names the field (body.api_key, header.origin); elsewhere a 403
                # is a missing scope (a message) or, with the session cookie, a CSRF problem
                signs_in = where == "POST /v1/session"
                assert _schema(responses["401"]) == (
                    "ProblemsPublic" if signs_in else "MessagePublic"), where
                assert _schema(responses["403"]) == (
                    "ProblemsPublic" if signs_in else "MessagePublic|ProblemsPublic"), where
            if "{" in path:
                assert _schema(responses["404"]) == "MessagePublic", where
            if "requestBody" in op:
                assert _schema(responses["413"]) == "ProblemsPublic", where
                assert _schema(responses["400"]) == "MessagePublic", where
    assert set(document["paths"]["/metrics"]["get"]["responses"]["200"]["content"]) == {
        "text/plain"}
    for conflicting in ("/v1/feedstocks", "/v1/alarms/{feeder_id}/{rule}/acknowledge",
                        "/v1/webhooks/deliveries/{outbox_id}/replay"):
        assert _schema(document["paths"][conflicting]["post"]["responses"]["409"]) == \
            "MessagePublic"


def _schema(response: dict[str, Any]) -> str:
    """The component a response refers to; ``A|B`` for any of several."""
    schema = response["content"]["application/json"]["schema"]
    refs: list[str] = [s["$ref"] for s in schema["anyOf"]] if "anyOf" in schema else [
        schema["$ref"]]
    return "|".join(ref.rsplit("/", 1)[-1] for ref in refs)
