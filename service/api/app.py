"""The FastAPI application: ``create_app(runtime)`` wires the middleware, routes, error handlers
and an OpenAPI document that says what the service answers (every status, every error shape).
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse
from fastapi.routing import APIRoute, APIRouter
from prometheus_client.exposition import CONTENT_TYPE_LATEST
from sqlalchemy import text
from starlette.responses import Response

from model import ModelError
from model.scene_io import field_path
from service.api.alarm_routes import router as alarm_router
from service.api.deps import ReadScope, State, dependant_scope
from service.api.docs import Responses, message, message_or_problems, problems
from service.api.history_routes import router as history_router
from service.api.key_routes import router as key_router
from service.api.middleware import BodyLimit, CachedReads, KeyGate, NulGuard
from service.api.page_routes import router as page_router
from service.api.params import query_checks
from service.api.readings_body import add_body_schemas
from service.api.routes import router
from service.api.session_routes import router as session_router
from service.api.webhook_routes import router as webhook_router
from service.db import SchemaNotAtHeadError, check_schema
from service.errors import InvalidInputError, ServiceError
from service.integrations.metrics import render as render_metrics
from service.runtime import Runtime
from service.schemas import HealthPublic, ReadinessPublic
from service.web.routes import router as web_router

log = logging.getLogger("plugwatch.api")

API_DESCRIPTION = """PlugWatch: compression screw feeder monitoring.

Every endpoint but `/healthz`, `/readyz` and `POST /v1/session` needs an API key
(`Authorization: Bearer <key>`; **Authorize** above), or the browser session cookie that
`POST /v1/session` exchanges for one (state-changing requests then send `X-CSRF-Token`),
with the scope it names (the bearer scheme's role): `read` (dashboards, reports), `operate`
(the control room: read, and acknowledge, comment, shelve and unshelve alarms), `ingest`
(adapters) or `admin` (configuration, keys, webhooks; everything). The key is checked before
the body is read. See docs/security.md.

Errors: 401 / 403 / 404 / 409 answer `{"detail": "why"}`; bad input (422) and a body too large
(413) answer `{"detail": [{"field", "reason", "index"?}]}`, one item per problem. A field is
named by where it is and its JSON path: `body.readings[17].value`, `body.geometry.nodes[2].x_m`,
`query.start`, `path.feeder_id`; `index` is a batch item's position. Units are part of every
field name (SI).
"""

PROBES = ("/healthz", "/readyz")
"""Routed first: a probe does not wait for every other route to be tried"""


def create_app(runtime: Runtime) -> FastAPI:
    """The PlugWatch API over ``runtime`` (see :func:`service.runtime.build_runtime`)."""
    settings = runtime.settings
    app = FastAPI(title="PlugWatch", version="1.0", description=API_DESCRIPTION)
    app.state.plugwatch = runtime
    routers = (router, alarm_router, webhook_router, key_router, history_router,
               session_router, page_router)
    for included in routers:
        app.include_router(included, dependencies=[Depends(query_checks)])
    app.include_router(web_router)
    _add_health(app)
    probes = [r for r in app.router.routes if getattr(r, "path", None) in PROBES]
    app.router.routes[:] = probes + [r for r in app.router.routes if r not in probes]
    _add_handlers(app)
    v1 = [r for source in routers for r in source.routes if isinstance(r, APIRoute)]
    health = [r for r in app.router.routes if isinstance(r, APIRoute)]
    _document_conflicts(alarm_router)
    _document_errors(v1, checks_query=True)
    _document_errors(health, checks_query=False)
    routes = v1 + health
    _document_bodies(app)
    app.add_middleware(CachedReads, runtime=runtime)
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)
    app.add_middleware(NulGuard)
    app.add_middleware(KeyGate, runtime=runtime, routes=routes)
    return app


def _add_health(app: FastAPI) -> None:
    @app.get("/healthz", tags=["health"])
    async def healthz() -> HealthPublic:  # no thread-pool hop: the floor of the stack
        """The process is alive."""
        return HealthPublic(status="alive")

    @app.get("/readyz", tags=["health"], responses={503: {"model": ReadinessPublic}},
             response_model_exclude_none=True)
    def readyz(state: State, response: Response) -> ReadinessPublic:
        """The database answers and its schema is at the code's head. Open to anyone, so it
        says no more than that: the database's own error goes to the service log."""
        try:
            with state.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            check_schema(state.engine)
        except SchemaNotAtHeadError as error:
            log.error("not ready: %s", error)
            response.status_code = 503
            return ReadinessPublic(status="not ready", reason="database schema behind the "
                                   "code: run `plugwatch db upgrade`")
        except Exception:
            log.exception("not ready: the database does not answer")
            response.status_code = 503
            return ReadinessPublic(status="not ready", reason="database unreachable (see the "
                                   "service log)")
        return ReadinessPublic(status="ready")

    @app.get("/metrics", tags=["health"], dependencies=[ReadScope],
             response_class=PlainTextResponse,
             responses={200: {"description": "Prometheus text exposition format"}})
    def metrics(state: State) -> Response:
        """Prometheus metrics: the plant's state from the database and this process's counters
        (docs/integrations.md lists them)."""
        return Response(render_metrics(state), media_type=CONTENT_TYPE_LATEST)


def _document_bodies(app: FastAPI) -> None:
    """The bodies the routes validate themselves (``POST /v1/readings``) in the document."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        cached = app.openapi_schema is not None
        schema = generate()
        if not cached:
            add_body_schemas(schema)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _document_conflicts(alarm_routes: APIRouter) -> None:
    """Every alarm action (a POST) may find the alarm in a state that forbids it: 409."""
    for route in alarm_routes.routes:
        if isinstance(route, APIRoute) and "POST" in (route.methods or ()):
            route.responses = {**message(409, "The alarm's state forbids this"),
                               **route.responses}


def _document_errors(routes: list[APIRoute], checks_query: bool) -> None:
    """Put in every operation's responses the errors the service answers it with, in the
    shapes it answers them (FastAPI's own 422 schema is not what the handlers send);
    ``checks_query``: the routes refuse unknown query parameters."""
    for route in routes:
        has_path = "{" in route.path_format
        errors: Responses = {}
        has_body = route.body_field is not None or "requestBody" in (route.openapi_extra or {})
        if checks_query or has_body or has_path:
            errors |= problems(422, "Bad input (an unknown query parameter too): every "
                               "problem, each naming its field")
        if has_body:
            errors |= problems(413, "The body is larger than PLUGWATCH_MAX_BODY_BYTES")
            errors |= message(400, "The body could not be decoded (not UTF-8)")
        if has_path:
            errors |= message(404, "Nothing with that id")
        if dependant_scope(route.dependant):
            errors |= message(401, "No key, or an unknown, revoked or expired key")
            errors |= message_or_problems(403, "The key lacks the scope (`detail`: why); with "
                                          "the session cookie, also a state-changing request "
                                          "without its X-CSRF-Token or from another Origin "
                                          "(`detail`: the field header.x-csrf-token or "
                                          "header.origin)")
        route.responses = {**errors, **route.responses}


def _validation_items(error: RequestValidationError) -> list[dict[str, Any]]:
    items = []
    for detail in error.errors():
        loc = tuple(detail.get("loc", ()))
        reason = str(detail.get("msg", "")).removeprefix("Value error, ")
        if detail.get("type") == "json_invalid":
            loc, reason = ("body",), f"not valid JSON at character {loc[-1]}: {reason}"
        item: dict[str, Any] = {"field": field_path(loc), "reason": reason}
        if len(loc) > 2 and loc[:2] == ("body", "readings") and isinstance(loc[2], int):
            item["index"] = loc[2]
        items.append(item)
    return items


def _add_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def on_validation(_request: Request, error: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _validation_items(error)}, status_code=422)

    @app.exception_handler(InvalidInputError)
    async def on_invalid(_request: Request, error: InvalidInputError) -> JSONResponse:
        return JSONResponse({"detail": [p.as_dict() for p in error.problems]},
                            status_code=error.status)

    @app.exception_handler(ServiceError)
    async def on_service(_request: Request, error: ServiceError) -> JSONResponse:
        return JSONResponse({"detail": str(error)}, status_code=error.status)

    @app.exception_handler(ModelError)
    async def on_model(_request: Request, error: ModelError) -> JSONResponse:
        field = getattr(error, "field", "")
        reason = getattr(error, "reason", str(error))
        return JSONResponse({"detail": [{"field": f"body.{field}" if field else "body",
                                         "reason": reason}]}, status_code=422)
