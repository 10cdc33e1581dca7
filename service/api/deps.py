"""FastAPI dependencies as ``Annotated`` aliases: the database session and API-key scopes."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from sqlalchemy.orm import Session

from service.auth import hash_key, verify_key
from service.runtime import Runtime


def app_runtime(request: Request) -> Runtime:
    runtime: Runtime = request.app.state.plugwatch
    return runtime


def db_session(runtime: Annotated[Runtime, Depends(app_runtime)]) -> Iterator[Session]:
    with runtime.sessions() as session:
        yield session


State = Annotated[Runtime, Depends(app_runtime)]
SessionDep = Annotated[Session, Depends(db_session)]


def _presented_key(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    if header.lower().startswith("bearer "):
        return header[7:].strip()
    return request.headers.get("x-api-key")


def require(scope: str) -> Callable[..., str]:
    """A dependency that admits only keys granting ``scope`` (401 without one, 403 if short);
    its value is the key's name, for the journal."""

    def check(request: Request, state: State) -> str:
        presented = _presented_key(request)
        if not presented:
            raise HTTPException(401, "API key required (Authorization: Bearer <key>)",
                                headers={"WWW-Authenticate": "Bearer"})
        key = _known_key(state, presented)
        if key is None:
            raise HTTPException(401, "invalid or revoked API key",
                                headers={"WWW-Authenticate": "Bearer"})
        if not (scope in key.scopes or "admin" in key.scopes):
            raise HTTPException(403, f"this key lacks the {scope!r} scope")
        return key.actor

    return check


KEY_CACHE_S = 10.0
"""How long a verified key is trusted without a database lookup (revocation delay) [s]"""


@dataclass(frozen=True, slots=True)
class _Key:
    actor: str
    scopes: frozenset[str]
    expires: float


_verified: dict[str, _Key] = {}


def _known_key(state: Runtime, presented: str) -> _Key | None:
    digest = hash_key(presented, state.settings.secret_key)
    cached = _verified.get(digest)
    if cached is not None and cached.expires > time.monotonic():
        return cached
    with state.sessions() as session:
        row = verify_key(session, presented, state.settings.secret_key)
    if row is None:
        _verified.pop(digest, None)
        return None
    if len(_verified) > 1000:
        _verified.clear()
    key = _Key(f"key:{row.name}#{row.id}", frozenset(row.scopes.split(",")),
               time.monotonic() + KEY_CACHE_S)
    _verified[digest] = key
    return key


ReadActor = Annotated[str, Depends(require("read"))]
AdminActor = Annotated[str, Depends(require("admin"))]
ReadScope = Depends(require("read"))
IngestScope = Depends(require("ingest"))
AdminScope = Depends(require("admin"))
