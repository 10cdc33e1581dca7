"""The ``POST /v1/readings`` body, validated once, straight from its bytes.

The fast path validates the raw bytes into plain records (:data:`READINGS_JSON`: no JSON tree,
no model instance per reading). A body it refuses takes the path FastAPI would have taken for
a ``body: ReadingsBatch`` parameter (decode the JSON, validate :class:`ReadingsBatch`) only to
name every problem the way the service always has: the same 400, the same 422 items.
"""

from __future__ import annotations

import email.message
import json
from typing import Any

from fastapi import HTTPException
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from service.ingest import Records
from service.schemas import READINGS_JSON, ReadingsBatch

BODY_SCHEMA = {"requestBody": {"content": {"application/json": {"schema": {
    "$ref": "#/components/schemas/ReadingsBatch"}}}, "required": True}}
"""The operation's request body in the OpenAPI document (what FastAPI wrote for the model)"""


def readings_body(body: bytes, content_type: str | None) -> Records:
    """The batch's readings, or the 400 / 422 FastAPI answers for the body."""
    if body and is_json(content_type):
        try:
            return Records(list(READINGS_JSON.validate_json(body)["readings"]))
        except ValidationError:
            pass
    return Records([item.model_dump() for item in diagnose(body, content_type).readings])


def is_json(content_type: str | None) -> bool:
    """FastAPI's rule (strict content type): ``application/json`` or ``application/*+json``."""
    if not content_type:
        return False
    message = email.message.Message()
    message["content-type"] = content_type
    if message.get_content_maintype() != "application":
        return False
    subtype = message.get_content_subtype()
    return subtype == "json" or subtype.endswith("+json")


def diagnose(body: bytes, content_type: str | None) -> ReadingsBatch:
    """Validate as FastAPI does for a model body parameter, raising what it raises."""
    if not body:
        raise RequestValidationError([{"type": "missing", "loc": ("body",),
                                       "msg": "Field required", "input": None}])
    decoded: Any = body
    if is_json(content_type):
        try:
            decoded = json.loads(body)
        except json.JSONDecodeError as error:
            raise RequestValidationError([{
                "type": "json_invalid", "loc": ("body", error.pos), "msg": "JSON decode error",
                "input": {}, "ctx": {"error": error.msg}}]) from error
        except ValueError as error:  # not UTF-8
            raise HTTPException(400, "There was an error parsing the body") from error
    try:
        return ReadingsBatch.model_validate(decoded, from_attributes=True)
    except ValidationError as error:
        raise RequestValidationError([{**detail, "loc": ("body", *detail["loc"])}
                                      for detail in error.errors()]) from None


def add_body_schemas(schema: dict[str, Any]) -> None:
    """Put :class:`ReadingsBatch` and what it refers to in the document's components (FastAPI
    adds only the models of the parameters it validates itself)."""
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    batch = ReadingsBatch.model_json_schema(ref_template="#/components/schemas/{model}")
    components.update(batch.pop("$defs", {}), ReadingsBatch=batch)
    schema["components"]["schemas"] = dict(sorted(components.items()))
