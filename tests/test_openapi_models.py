"""Every endpoint answers with a Public model: its documented success response is a named
schema (or a list of one), never an untyped object, so the OpenAPI document is a contract a
client can generate code from. Non-JSON answers (Prometheus text, CSV, an event stream, 204)
say their media type instead."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

NOT_JSON = {"text/plain", "text/csv", "text/event-stream", "text/html"}


def named(schema: dict[str, Any]) -> bool:
    """A ``$ref`` to a component, or an array of them."""
    if "$ref" in schema:
        return True
    return schema.get("type") == "array" and "$ref" in schema.get("items", {})


def test_every_success_response_is_a_named_model(client: TestClient) -> None:
    document = client.get("/openapi.json").json()
    untyped = []
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            for status, response in operation["responses"].items():
                if not status.startswith("2") or status == "204":
                    continue
                content = response.get("content", {})
                media = set(content)
                if media and media <= NOT_JSON:
                    continue
                schema = content.get("application/json", {}).get("schema", {})
                if not named(schema):
                    untyped.append(f"{method.upper()} {path} {status}: {schema or 'no schema'}")
    assert not untyped, "\n".join(untyped)


def test_the_check_tells_a_model_from_a_bare_dict() -> None:
    assert named({"$ref": "#/components/schemas/FeederPublic"})
    assert named({"type": "array", "items": {"$ref": "#/components/schemas/AlarmPublic"}})
    assert not named({"type": "object", "additionalProperties": True})
    assert not named({})
