"""The FastAPI application: ``create_app(settings)`` wires storage, the pipeline and routes."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST
from sqlalchemy import text
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from model import ModelError
from model.scene_io import field_path
from service.api.alarm_routes import router as alarm_router
from service.api.deps import ReadScope, State
from service.api.history_routes import router as history_router
from service.api.routes import router
from service.api.webhook_routes import router as webhook_router
from service.db import SchemaNotAtHeadError, check_schema
from service.errors import InvalidInputError, ServiceError
from service.runtime import Runtime
from service.schemas import HealthPublic, ReadinessPublic

API_DESCRIPTION = """PlugWatch: compression screw feeder monitoring.

Every endpoint but `/healthz` and `/readyz` needs an API key (`Authorization: Bearer <key>`)
with the scope it names: `read` (control room), `ingest` (adapters) or `admin` (configuration).
Units are part of every field name (SI).
"""


class BodyLimit:
    """Refuse request bodies larger than ``limit`` bytes with 413, before parsing them."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            await _too_large(self.limit)(scope, receive, send)
            return
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:
                raise _BodyTooLarge
            return message

        try:
            await self.app(scope, counted, send)
        except _BodyTooLarge:
            await _too_large(self.limit)(scope, receive, send)


class _BodyTooLarge(Exception):
    pass


def _too_large(limit: int) -> JSONResponse:
    return JSONResponse({"detail": [{"field": "body", "reason": f"request body exceeds "
                                     f"{limit} bytes"}]}, status_code=413)


def _validation_items(error: RequestValidationError) -> list[dict[str, Any]]:
    items = []
    for detail in error.errors():
        loc = tuple(detail.get("loc", ()))
        item: dict[str, Any] = {"field": field_path(loc), "reason": detail.get("msg", "")}
        if len(loc) > 2 and loc[:2] == ("body", "readings") and isinstance(loc[2], int):
            item["index"] = loc[2]
        items.append(item)
    return items


def create_app(runtime: Runtime) -> FastAPI:
    """The PlugWatch API over ``runtime`` (see :func:`service.runtime.build_runtime`)."""
    settings = runtime.settings
    app = FastAPI(title="PlugWatch", version="1.0", description=API_DESCRIPTION)
    app.state.plugwatch = runtime
    app.state.metrics = CollectorRegistry()
    app.include_router(router)
    app.include_router(alarm_router)
    app.include_router(webhook_router)
    app.include_router(history_router)
    _add_health(app)
    _add_handlers(app)
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)
    return app


def _add_health(app: FastAPI) -> None:
    @app.get("/healthz", tags=["health"])
    def healthz() -> HealthPublic:
        """The process is alive."""
        return HealthPublic(status="alive")

    @app.get("/readyz", tags=["health"], responses={503: {"model": ReadinessPublic}},
             response_model_exclude_none=True)
    def readyz(state: State, response: Response) -> ReadinessPublic:
        """The database answers and its schema is at the code's head."""
        try:
            with state.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            check_schema(state.engine)
        except SchemaNotAtHeadError as error:
            response.status_code = 503
            return ReadinessPublic(status="not ready", reason=str(error))
        except Exception as error:
            response.status_code = 503
            return ReadinessPublic(status="not ready", reason=f"database: {error}")
        return ReadinessPublic(status="ready")

    @app.get("/metrics", tags=["health"], dependencies=[ReadScope])
    def metrics(request: Request) -> Response:
        """Prometheus metrics."""
        return Response(generate_latest(request.app.state.metrics),
                        media_type=CONTENT_TYPE_LATEST)


def _add_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def on_validation(_request: Request, error: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _validation_items(error)}, status_code=422)

    @app.exception_handler(InvalidInputError)
    async def on_invalid(_request: Request, error: InvalidInputError) -> JSONResponse:
        return JSONResponse({"detail": [p.as_dict() for p in error.problems]}, status_code=422)

    @app.exception_handler(ServiceError)
    async def on_service(_request: Request, error: ServiceError) -> JSONResponse:
        return JSONResponse({"detail": str(error)}, status_code=error.status)

    @app.exception_handler(ModelError)
    async def on_model(_request: Request, error: ModelError) -> JSONResponse:
        field = getattr(error, "field", "body")
        return JSONResponse({"detail": [{"field": field, "reason": getattr(error, "reason",
                                                                           str(error))}]},
                            status_code=422)
