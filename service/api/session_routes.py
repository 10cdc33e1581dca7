"""The /v1/session routes: sign in with an API key for a session cookie, read the session (its
CSRF token), sign out.

Each handler translates HTTP to one call of :mod:`service.sessions`; the key gate
(:mod:`service.api.middleware`) has checked the cookie, its CSRF token and ``Origin``.
"""

# no `from __future__ import annotations`: FastAPI must see the Security dependency's
# annotation as an object

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, Security
from fastapi.security import APIKeyCookie
from starlette.responses import Response

from core.clock import now_us
from service import sessions
from service.api.deps import SessionDep, State
from service.api.docs import message, message_or_problems, problems
from service.schemas import SessionCreate, SessionPublic

router = APIRouter(prefix="/v1", tags=["session"])

SESSION_SCHEME = APIKeyCookie(
    name=sessions.SESSION_COOKIE, auto_error=False, scheme_name="session",
    description="The browser session cookie (POST /v1/session); its state-changing requests "
    "send X-CSRF-Token (docs/security.md)")
NO_SESSION = "no session: sign in with POST /v1/session"


def current_session(request: Request,
                    _cookie: Annotated[str | None, Security(SESSION_SCHEME)]
                    ) -> sessions.WebSession:
    """The session the key gate resumed from the cookie (a bearer key is not a session)."""
    web: sessions.WebSession | None = getattr(request.state, "web_session", None)
    if web is None:
        raise HTTPException(401, NO_SESSION)
    return web


CurrentSession = Annotated[sessions.WebSession, Depends(current_session)]
SESSION_ERRORS = {**message(401, "No session cookie, or its session or key has ended"),
                  **message_or_problems(403, "With the cookie: a wrong Origin, or (sign-out) "
                                        "no or a wrong X-CSRF-Token; the field names which")}


@router.post("/session", status_code=201, responses={
    **problems(401, "The API key is unknown, revoked or expired (field body.api_key)"),
    **problems(403, "An Origin header other than this service's own (field header.origin)")})
def session_create(body: SessionCreate, session: SessionDep, state: State,
                   request: Request, response: Response) -> SessionPublic:
    """Sign in: exchange an API key for a session acting with its scope, as the HttpOnly,
    `SameSite=Strict` cookie `plugwatch_session` (`Secure` over HTTPS). It lasts
    PLUGWATCH_SESSION_TTL_S, never past the key's expiry, and ends when the key is revoked.
    With the cookie, every POST, PUT, PATCH and DELETE sends `X-CSRF-Token: <csrf_token>`;
    an `Authorization` header, when sent, wins and needs none."""
    settings = state.settings
    web, cookie = sessions.open_session(session, body.api_key, settings.secret_key,
                                        settings.session_ttl_s)
    session.commit()
    max_age_s = max(0, round((web.expires_us - now_us()) / 1e6))
    response.set_cookie(sessions.SESSION_COOKIE, cookie, max_age=max_age_s, path="/",
                        httponly=True, samesite="strict", secure=request.url.scheme == "https")
    return web.public()


@router.get("/session", responses=SESSION_ERRORS)
def session_get(web: CurrentSession) -> SessionPublic:
    """The session of the cookie sent: its key, scope, CSRF token and end."""
    return web.public()


@router.delete("/session", status_code=204, response_class=Response, responses=SESSION_ERRORS)
def session_delete(web: CurrentSession, session: SessionDep) -> Response:
    """Sign out: the session ends server-side (its cookie no longer works anywhere) and the
    cookie is cleared."""
    sessions.close_session(session, web.id)
    session.commit()
    response = Response(status_code=204)
    response.delete_cookie(sessions.SESSION_COOKIE, path="/", httponly=True, samesite="strict")
    return response
