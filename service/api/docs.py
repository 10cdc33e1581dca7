"""How the routes document the errors they answer, in the shapes the handlers send."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

from service.schemas import MessagePublic, ProblemsPublic

Responses = dict[int | str, dict[str, Any]]


def message(status: int, description: str) -> Responses:
    """``status`` answered with ``{"detail": "why"}``."""
    return {status: _json(MessagePublic, description)}


def problems(status: int, description: str) -> Responses:
    """``status`` answered with ``{"detail": [{"field", "reason", "index"?}]}``."""
    return {status: _json(ProblemsPublic, description)}


def _json(model: type[BaseModel], description: str) -> dict[str, Any]:
    # errors are JSON whatever the route's own media type (/metrics answers text/plain)
    return {"model": model, "description": description, "content": {"application/json": {
        "schema": {"$ref": f"#/components/schemas/{model.__name__}"}}}}


def message_or_problems(status: int, description: str) -> Responses:
    """``status`` answered with ``{"detail": "why"}`` or ``{"detail": [{"field", "reason"}]}``."""
    return {status: {"model": MessagePublic, "description": description, "content": {
        "application/json": {"schema": {"anyOf": [
            {"$ref": f"#/components/schemas/{model.__name__}"}
            for model in (MessagePublic, ProblemsPublic)]}}}}}
