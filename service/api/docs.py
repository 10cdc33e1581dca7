"""How the routes document the errors they answer, in the shapes the handlers send."""

from __future__ import annotations

from typing import Any

from service.schemas import MessagePublic, ProblemsPublic

Responses = dict[int | str, dict[str, Any]]


def message(status: int, description: str) -> Responses:
    """``status`` answered with ``{"detail": "why"}``."""
    return {status: {"model": MessagePublic, "description": description}}


def problems(status: int, description: str) -> Responses:
    """``status`` answered with ``{"detail": [{"field", "reason", "index"?}]}``."""
    return {status: {"model": ProblemsPublic, "description": description}}
