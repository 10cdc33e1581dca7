"""Browser sessions: an API key exchanged once (``POST /v1/session``) for an HttpOnly,
``SameSite=Strict`` cookie holding a signed opaque token, with a CSRF token for the page's
state-changing requests.

The cookie is ``<token>.<signature>``: the token is 256 random bits, the signature its
HMAC-SHA256 with the server secret (a forged or altered cookie is refused before any query),
and the row stores only the token's HMAC, like a key's. The key gate keeps the sessions it
resumed like the keys it verified (:mod:`service.read_cache`): signing out or revoking the key
in this process ends the session on the next request, in another process sharing the database
within ``PLUGWATCH_CACHE_TTL_S`` (1 s); the session's or its key's expiry at that time.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets
from dataclasses import dataclass

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from core.clock import from_us, now_us
from service.auth import SCOPES, ApiKey, Unauthenticated, authenticate, hash_key
from service.errors import FieldProblem, InvalidInputError
from service.schemas import SessionPublic
from service.tables import ApiKeyRow, WebSessionRow

SESSION_COOKIE = "plugwatch_session"
CSRF_HEADER = "x-csrf-token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
"""Methods that change nothing: no CSRF token needed"""
BROADEST_FIRST = ("admin", "operate", "ingest", "read")
KEEP_ENDED_US = 86_400_000_000
"""An ended session's row is kept this long (its 401 says why), then deleted [µs]"""
_SIGNING_CONTEXT = b"plugwatch-session-cookie:"
"""Keeps the cookie's signature apart from every other use of the secret"""


class BadCredentialsError(InvalidInputError):
    """The API key given to sign in is unknown, revoked or expired (401, naming the field)."""

    status = 401


@dataclass(frozen=True, slots=True)
class WebSession:
    """A session that authenticated a request."""

    id: int
    key: ApiKey
    csrf_token: str
    expires_us: int

    def public(self) -> SessionPublic:
        scopes = [s for s in BROADEST_FIRST if s in self.key.scopes]
        return SessionPublic(key_id=self.key.id, key_name=self.key.name, scope=scopes[0],
                             scopes=scopes, csrf_token=self.csrf_token,
                             expires_at=from_us(self.expires_us))


def _signature(token: str, secret_key: str) -> str:
    digest = hmac.new(secret_key.encode(), _SIGNING_CONTEXT + token.encode(),
                      hashlib.sha256).digest()
    return base64.urlsafe_b64encode(digest).rstrip(b"=").decode()


def sign(token: str, secret_key: str) -> str:
    """The cookie's value for ``token``."""
    return f"{token}.{_signature(token, secret_key)}"


def unsign(value: str, secret_key: str) -> str | None:
    """The token a cookie value carries, or None if its signature is not ours."""
    token, _, signature = value.rpartition(".")
    if not token or not hmac.compare_digest(signature, _signature(token, secret_key)):
        return None
    return token


def open_session(session: Session, api_key: str, secret_key: str,
                 ttl_s: float) -> tuple[WebSession, str]:
    """Sign in with ``api_key``: the new session and its cookie's value. A key that does not
    authenticate raises :class:`BadCredentialsError` naming ``body.api_key``."""
    try:
        key = authenticate(session, api_key, secret_key)
    except Unauthenticated as error:
        raise BadCredentialsError([FieldProblem("body.api_key", str(error))]) from None
    row = session.get(ApiKeyRow, key.id)
    assert row is not None  # authenticate found it a moment ago
    now = now_us()
    expires_us = now + round(ttl_s * 1e6)
    if row.expires_us is not None:
        expires_us = min(expires_us, row.expires_us)
    forget_ended(session, now)
    token = secrets.token_urlsafe(32)
    stored = WebSessionRow(token_hash=hash_key(token, secret_key), key_id=key.id,
                           csrf_token=secrets.token_urlsafe(32), created_us=now,
                           expires_us=expires_us)
    session.add(stored)
    session.flush()
    return WebSession(stored.id, key, stored.csrf_token, expires_us), sign(token, secret_key)


def forget_ended(session: Session, now: int) -> None:
    """Delete sessions that ended (expired or signed out) over :data:`KEEP_ENDED_US` ago:
    sign-ins are rare, so doing it at each keeps the table to the sessions of a day."""
    cutoff = now - KEEP_ENDED_US
    session.execute(delete(WebSessionRow).where(
        (WebSessionRow.expires_us < cutoff) | (WebSessionRow.revoked_us < cutoff)))


def resume_session(session: Session, cookie: str, secret_key: str) -> WebSession:
    """The session a request's cookie stands for; raise :class:`Unauthenticated` saying why
    not (forged, unknown, signed out, expired, or its key revoked or expired)."""
    token = unsign(cookie, secret_key)
    found = session.execute(
        select(WebSessionRow, ApiKeyRow).join(ApiKeyRow, ApiKeyRow.id == WebSessionRow.key_id)
        .where(WebSessionRow.token_hash == hash_key(token, secret_key))).first() if token else None
    if found is None:
        raise Unauthenticated("invalid session: sign in again (POST /v1/session)")
    row, key = found
    now = now_us()
    if row.revoked_us is not None:
        raise Unauthenticated("this session was signed out: sign in again")
    if key.revoked_us is not None:
        raise Unauthenticated("this session's API key was revoked at "
                              f"{from_us(key.revoked_us).isoformat()}")
    if key.expires_us is not None and key.expires_us <= now:
        raise Unauthenticated(f"this session's API key expired at "
                              f"{from_us(key.expires_us).isoformat()}")
    if row.expires_us <= now:
        raise Unauthenticated(f"this session expired at {from_us(row.expires_us).isoformat()}: "
                              "sign in again")
    scopes = frozenset(s for s in key.scopes.split(",") if s in SCOPES)
    return WebSession(row.id, ApiKey(key.id, key.prefix, key.name, scopes, key.expires_us),
                      row.csrf_token, row.expires_us)


def close_session(session: Session, session_id: int) -> None:
    """Sign out: the session's cookie no longer works, in any process."""
    session.execute(update(WebSessionRow).where(WebSessionRow.id == session_id,
                                                WebSessionRow.revoked_us.is_(None))
                    .values(revoked_us=now_us()))
    session.flush()


def csrf_problem(method: str, origin: str | None, own_origin: str, csrf_header: str | None,
                 web: WebSession) -> FieldProblem | None:
    """Why a request made with the session cookie must be refused (403), or None: for a
    state-changing method, an ``Origin`` other than the service's own, or no or a wrong
    ``X-CSRF-Token``. Safe methods change nothing and need neither."""
    if method in SAFE_METHODS:
        return None
    problem = origin_problem(origin, own_origin)
    if problem:
        return problem
    if not csrf_header:
        return FieldProblem(f"header.{CSRF_HEADER}", "required with the session cookie: the "
                            "csrf_token of POST /v1/session or GET /v1/session")
    if not hmac.compare_digest(csrf_header, web.csrf_token):
        return FieldProblem(f"header.{CSRF_HEADER}", "does not match this session's csrf_token")
    return None


def origin_problem(origin: str | None, own_origin: str) -> FieldProblem | None:
    """An ``Origin`` header, when sent, must be the service's own (scheme://host[:port])."""
    if origin is None or origin == own_origin:
        return None
    return FieldProblem("header.origin", f"must be this service's own origin ({own_origin}) "
                        "for requests made with the session cookie")


def still_valid(session: Session, key_id: int, session_id: int | None) -> bool:
    """Whether the key (and the session, if one) that opened a long-lived request may still
    act: neither revoked nor expired (an event stream asks at every ping)."""
    now = now_us()
    key = session.get(ApiKeyRow, key_id)
    if key is None or key.revoked_us is not None or (key.expires_us is not None
                                                     and key.expires_us <= now):
        return False
    if session_id is None:
        return True
    web = session.get(WebSessionRow, session_id)
    return web is not None and web.revoked_us is None and web.expires_us > now
