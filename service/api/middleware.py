"""What runs before FastAPI reads a request (pure ASGI, outermost first):

1. :class:`KeyGate`: the API key (a bearer key, or the session cookie standing for one, with
   its CSRF token and ``Origin`` check; 401), and the route's scope (403), before a byte of
   the body is read or parsed. A key or session it verified is kept in a
   :class:`service.read_cache.ReadCache` (by its HMAC, never in clear), so a known key costs
   no query and no thread-pool hop; a miss looks it up in the thread pool;
2. :class:`NulGuard`: a NUL character in the path or the query string (422; PostgreSQL cannot
   hold one in a text value);
3. :class:`BodyLimit`: a body larger than the limit (413), declared or sent chunked;
4. :class:`CachedReads`: a feeder's prediction or status (``GET``, no query) this process
   holds in its read cache (:mod:`service.feeder_reads`), answered before FastAPI routes the
   request and solves its dependencies (most of what a cached read cost); anything else, and
   a miss, goes on to the route, which reads the database and keeps what it read.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import TypeVar
from urllib.parse import parse_qsl

from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool
from starlette.requests import cookie_parser
from starlette.responses import JSONResponse
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from core.limits import MAX_ID
from service.api.deps import NO_KEY, JSONBytes, dependant_scope, scope_refusal
from service.auth import ApiKey, Unauthenticated, authenticate, hash_key
from service.errors import FieldProblem
from service.read_cache import FOREVER_US, ReadCache
from service.runtime import Runtime
from service.sessions import (
    CSRF_HEADER,
    SESSION_COOKIE,
    WebSession,
    csrf_problem,
    origin_problem,
    resume_session,
)

PROTECTED = ("/v1/", "/metrics")
"""Paths that need a key (everything but /healthz, /readyz and the documentation)"""
SIGN_IN_PATH = "/v1/session"
"""POST here exchanges a key in the body for a session cookie: no key in the headers"""
NUL_REASON = "must not contain NUL (U+0000) characters"
MAX_REMEMBERED_PATHS = 4_096
"""(method, path) pairs whose scope the key gate remembers; past that it starts again"""
V = TypeVar("V", ApiKey, WebSession)
"""What the key gate verifies and keeps: a key or a browser session"""


class KeyGate:
    """Authenticate the request's key and check its route's scope before anything else."""

    def __init__(self, app: ASGIApp, runtime: Runtime, routes: list[APIRoute]) -> None:
        self.app, self.runtime = app, runtime
        self.scopes = [(route, needed) for route in routes
                       if (needed := dependant_scope(route.dependant)) is not None]
        """Each route with the scope it needs"""
        self.needed: dict[tuple[str, str], str | None] = {}
        """The scope each (method, path) asked lately needs"""
        self.verified: ReadCache[str, ApiKey | WebSession] = ReadCache(
            runtime.settings.cache_ttl_s)
        """Keys and sessions verified lately, by the HMAC of the bearer key or cookie"""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith(PROTECTED):
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        if scope["path"] == SIGN_IN_PATH and scope["method"] == "POST":
            await self._sign_in(scope, receive, send, headers)
            return
        cookie = _session_cookie(headers)
        try:
            if "authorization" in headers or cookie is None:  # a bearer key wins
                key = await self._key(_bearer(headers))
            else:
                web = await self._session(cookie)
                key = web.key
        except Unauthenticated as error:
            await _unauthorized(str(error))(scope, receive, send)
            return
        if "authorization" not in headers and cookie is not None:
            problem = csrf_problem(scope["method"], headers.get("origin"), _own_origin(scope,
                                   headers), headers.get(CSRF_HEADER), web)
            if problem:
                await _forbidden(problem)(scope, receive, send)
                return
            scope.setdefault("state", {})["web_session"] = web
        needed = self._route_scope(scope)
        refusal = scope_refusal(key, needed) if needed else None
        if refusal:
            await JSONResponse({"detail": refusal}, status_code=403)(scope, receive, send)
            return
        scope.setdefault("state", {})["api_key"] = key
        await self.app(scope, receive, send)

    async def _key(self, presented: str | None) -> ApiKey:
        if presented is None:
            raise Unauthenticated(NO_KEY)
        return await self._verified("key:" + hash_key(presented, self.runtime.settings.secret_key),
                                    ApiKey, lambda: self._authenticate(presented),
                                    lambda key: _until(key.expires_us))

    async def _session(self, cookie: str) -> WebSession:
        return await self._verified(
            "session:" + hash_key(cookie, self.runtime.settings.secret_key), WebSession,
            lambda: self._resume(cookie),
            lambda web: min(web.expires_us, _until(web.key.expires_us)))

    async def _verified(self, digest: str, kind: type[V], verify: Callable[[], V],
                        until_us: Callable[[V], int]) -> V:
        """What ``verify`` finds for ``digest`` (in the thread pool), kept until ``until_us``
        of it or the cache's own rules end it."""
        found = self.verified.get(digest)
        if isinstance(found, kind):
            return found
        generation = self.verified.mark(digest)
        found = await run_in_threadpool(verify)
        self.verified.put(digest, found, generation, until_us(found))
        return found

    def _authenticate(self, presented: str) -> ApiKey:
        with self.runtime.sessions() as session:
            return authenticate(session, presented, self.runtime.settings.secret_key)

    def _resume(self, cookie: str) -> WebSession:
        with self.runtime.sessions() as session:
            return resume_session(session, cookie, self.runtime.settings.secret_key)

    async def _sign_in(self, scope: Scope, receive: Receive, send: Send,
                       headers: dict[str, str]) -> None:
        """Signing in needs no key (the body holds it), only a same-origin ``Origin``."""
        problem = origin_problem(headers.get("origin"), _own_origin(scope, headers))
        if problem:
            await _forbidden(problem)(scope, receive, send)
            return
        await self.app(scope, receive, send)

    def _route_scope(self, scope: Scope) -> str | None:
        """The scope the request's route needs (remembered per method and path: matching
        every route in turn costs more than the rest of a cached read)."""
        asked = (scope["method"], scope["path"])
        if asked in self.needed:
            return self.needed[asked]
        needed = None
        for route, wanted in self.scopes:
            if route.matches(scope)[0] == Match.FULL:
                needed = wanted
                break
        if len(self.needed) >= MAX_REMEMBERED_PATHS:
            self.needed.clear()
        self.needed[asked] = needed
        return needed


def _until(expires_us: int | None) -> int:
    return FOREVER_US if expires_us is None else expires_us


def _headers(scope: Scope) -> dict[str, str]:
    """The request's headers by lower-case name (the first of repeated ones)."""
    found: dict[str, str] = {}
    for name, value in scope.get("headers") or []:
        found.setdefault(name.decode("latin-1").lower(), value.decode("latin-1"))
    return found


def _bearer(headers: dict[str, str]) -> str | None:
    kind, _, credentials = headers.get("authorization", "").partition(" ")
    if kind.lower() == "bearer" and credentials.strip():
        return credentials.strip()
    return None


def _session_cookie(headers: dict[str, str]) -> str | None:
    return cookie_parser(headers.get("cookie", "")).get(SESSION_COOKIE) or None


def _own_origin(scope: Scope, headers: dict[str, str]) -> str:
    """``scheme://host[:port]`` as the client addressed this service (its Host header)."""
    return f"{scope.get('scheme', 'http')}://{headers.get('host', '')}"


def _forbidden(problem: FieldProblem) -> JSONResponse:
    return JSONResponse({"detail": [problem.as_dict()]}, status_code=403)


def _unauthorized(reason: str) -> JSONResponse:
    return JSONResponse({"detail": reason}, status_code=401,
                        headers={"WWW-Authenticate": "Bearer"})


class NulGuard:
    """Refuse a NUL character anywhere in the path or the query string, naming the field."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        field = _nul_field(scope) if scope["type"] == "http" else None
        if field is None:
            await self.app(scope, receive, send)
            return
        await JSONResponse({"detail": [{"field": field, "reason": NUL_REASON}]},
                           status_code=422)(scope, receive, send)


def _nul_field(scope: Scope) -> str | None:
    if "\x00" in scope["path"]:
        return "path"
    query: bytes = scope.get("query_string", b"")
    if b"%00" not in query and b"\x00" not in query:
        return None
    for name, value in parse_qsl(query.decode("latin-1"), keep_blank_values=True):
        if "\x00" in name or "\x00" in value:
            return f"query.{name.replace(chr(0), '')}"
    return None


class BodyLimit:
    """Refuse request bodies larger than ``limit`` bytes with 413, before parsing them: a
    declared length at once, a chunked body as soon as it passes the limit (the body is read
    here, then handed on whole)."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            await self._too_large(scope, receive, send)
            return
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away
            chunk: bytes = message.get("body", b"")
            size += len(chunk)
            if size > self.limit:
                await self._too_large(scope, receive, send)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        await self.app(scope, _replay(b"".join(chunks), receive), send)

    async def _too_large(self, scope: Scope, receive: Receive, send: Send) -> None:
        await JSONResponse({"detail": [{"field": "body", "reason": f"request body exceeds "
                                        f"{self.limit} bytes"}]},
                           status_code=413)(scope, receive, send)


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that hands over ``body`` once, then the client's own messages
    (a disconnect)."""
    sent = False

    async def replayed() -> Message:
        nonlocal sent
        if sent:
            return await receive()
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    return replayed


CACHED_READ = re.compile(r"/v1/feeders/([1-9][0-9]{0,9})/(prediction|status)")
"""The reads :class:`CachedReads` may answer (an id as FastAPI reads it: no sign, no leading
zero; anything else goes to the route, which answers or refuses it)"""


class CachedReads:
    """Answer a cached prediction or status without routing, a dependency or a thread hop."""

    def __init__(self, app: ASGIApp, runtime: Runtime) -> None:
        self.app, self.runtime = app, runtime

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        answer = self._cached(scope) if scope["type"] == "http" else None
        if answer is None:
            await self.app(scope, receive, send)
            return
        await JSONBytes(answer)(scope, receive, send)

    def _cached(self, scope: Scope) -> bytes | None:
        if scope["method"] != "GET" or scope.get("query_string"):
            return None
        match = CACHED_READ.fullmatch(scope["path"])
        if match is None or int(match[1]) > MAX_ID:
            return None
        reads, feeder_id = self.runtime.reads, int(match[1])
        found = (reads.cached_prediction(feeder_id) if match[2] == "prediction"
                 else reads.cached_status(feeder_id))
        return None if found is None else found.model_dump_json().encode()
