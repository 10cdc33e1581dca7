"""FastAPI dependencies as ``Annotated`` aliases: the database session and API-key scopes.

The key itself is checked by :class:`service.api.middleware.KeyGate` before the request's body
is read; these dependencies declare each route's scope (in the OpenAPI document too, as the
bearer scheme's role), check it again and hand the route the key that acted.
"""

# no `from __future__ import annotations`: each scope's dependency is a closure whose
# annotation FastAPI must see as an object, not as a string to look up in the module

from collections.abc import AsyncIterator, Callable, Coroutine
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, Response, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from service.auth import ApiKey
from service.runtime import Runtime

BEARER = HTTPBearer(auto_error=False, scheme_name="apiKey",
                    description="An API key: `Authorization: Bearer pw_...` (docs/security.md)")


# The dependencies are coroutines: FastAPI runs a plain function dependency in the thread
# pool, a hop per dependency per request (most of a cached prediction's latency); these do no
# I/O but the session's close, a rollback that returns its connection to the pool.


async def app_runtime(request: Request) -> Runtime:
    runtime: Runtime = request.app.state.plugwatch
    return runtime


async def db_session(runtime: Annotated[Runtime, Depends(app_runtime)]
                     ) -> AsyncIterator[Session]:
    with runtime.sessions() as session:
        yield session


State = Annotated[Runtime, Depends(app_runtime)]
SessionDep = Annotated[Session, Depends(db_session)]


def require(scope: str) -> Callable[..., Coroutine[Any, Any, str]]:
    """A dependency admitting only keys granting ``scope`` (the gate answered 401 already for
    no key; 403 if it lacks the scope); its value names the key, for the journal."""

    bearer = Annotated[HTTPAuthorizationCredentials | None, Security(BEARER, scopes=[scope])]

    async def check(request: Request, _credentials: bearer) -> str:
        key: ApiKey | None = getattr(request.state, "api_key", None)
        if key is None:
            raise HTTPException(401, NO_KEY, headers={"WWW-Authenticate": "Bearer"})
        refusal = scope_refusal(key, scope)
        if refusal:
            raise HTTPException(403, refusal)
        return key.actor

    check.required_scope = scope  # type: ignore[attr-defined]
    return check


NO_KEY = "API key required (Authorization: Bearer <key>)"


def scope_refusal(key: ApiKey, scope: str) -> str | None:
    """Why ``key`` may not act where ``scope`` is needed (403), or None."""
    return None if key.grants(scope) else f"this key lacks the {scope!r} scope"


def dependant_scope(dependant: object) -> str | None:
    """The scope a route's dependencies (made by :func:`require`) demand; None if open."""
    for sub in getattr(dependant, "dependencies", []):
        found = getattr(sub.call, "required_scope", None) or dependant_scope(sub)
        if found:
            return str(found)
    return None


ReadActor = Annotated[str, Depends(require("read"))]
OperateActor = Annotated[str, Depends(require("operate"))]
AdminActor = Annotated[str, Depends(require("admin"))]
ReadScope = Depends(require("read"))
IngestScope = Depends(require("ingest"))
AdminScope = Depends(require("admin"))


class JSONBytes(Response):
    """A JSON answer already serialised (by pydantic, straight from the model)."""

    media_type = "application/json"
