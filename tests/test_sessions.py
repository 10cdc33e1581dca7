"""Browser sessions (POST/GET/DELETE /v1/session) and their CSRF defence, on both engines:
the cookie stands for its key, with its scope, until sign-out, the key's revocation or expiry,
or its own expiry; state-changing requests made with it need the CSRF token and a same-origin
``Origin``; a bearer key keeps working as before."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select, update

from conftest import make_key
from core.clock import now_us
from service.db import make_engine, session_factory
from service.settings import Settings
from service.tables import WebSessionRow

OWN_ORIGIN = "http://testserver"
FEEDSTOCK = {"name": "wood chips", "wall_friction_angle_deg": 21.8,
             "internal_friction_angle_deg": 50.0}


def sign_in(client: TestClient, headers: dict[str, str]) -> tuple[str, dict[str, Any]]:
    """The cookie's value and the session for the key in ``headers``; the client keeps no
    cookie of its own (each request below says what it sends)."""
    key = headers["Authorization"].removeprefix("Bearer ")
    r = client.post("/v1/session", json={"api_key": key})
    assert r.status_code == 201, r.text
    cookie = r.cookies["plugwatch_session"]
    client.cookies.clear()
    return cookie, r.json()


def with_cookie(cookie: str, **headers: str) -> dict[str, str]:
    return {"Cookie": f"plugwatch_session={cookie}", **headers}


def test_sign_in_sets_a_strict_http_only_cookie(client: TestClient, settings: Settings,
                                                admin: dict[str, str]) -> None:
    key = admin["Authorization"].removeprefix("Bearer ")
    r = client.post("/v1/session", json={"api_key": key})
    assert r.status_code == 201
    flags = [p.strip().lower() for p in r.headers["set-cookie"].split(";")]
    assert flags[0].startswith("plugwatch_session=")
    assert "httponly" in flags and "samesite=strict" in flags and "path=/" in flags
    assert f"max-age={int(settings.session_ttl_s)}" in flags
    assert "secure" not in flags  # plain HTTP here; Secure over HTTPS
    body = r.json()
    assert body["scope"] == "admin" and body["key_name"] == "test" and body["csrf_token"]
    ends = datetime.fromisoformat(body["expires_at"])
    assert abs(ends - datetime.now(UTC) - timedelta(seconds=settings.session_ttl_s)) < timedelta(
        seconds=60)
    cookie = r.cookies["plugwatch_session"]
    assert key not in cookie  # opaque: never the key
    client.cookies.clear()
    again = client.get("/v1/session", headers=with_cookie(cookie))
    assert again.status_code == 200 and again.json() == body


def test_a_bad_key_is_401_naming_the_field(client: TestClient) -> None:
    r = client.post("/v1/session", json={"api_key": "pw_0123456789ab_" + "x" * 43})
    assert r.status_code == 401
    assert r.json() == {"detail": [{"field": "body.api_key", "reason": "invalid API key"}]}
    assert "set-cookie" not in r.headers


def test_the_cookie_reads_and_its_state_changes_need_the_csrf_token(
        client: TestClient, admin: dict[str, str]) -> None:
    cookie, session = sign_in(client, admin)
    assert client.get("/v1/feeders", headers=with_cookie(cookie)).status_code == 200
    refused = client.post("/v1/feedstocks", json=FEEDSTOCK, headers=with_cookie(cookie))
    assert refused.status_code == 403
    assert refused.json()["detail"][0]["field"] == "header.x-csrf-token"
    wrong = client.post("/v1/feedstocks", json=FEEDSTOCK,
                        headers=with_cookie(cookie, **{"X-CSRF-Token": "not-the-token"}))
    assert wrong.status_code == 403 and wrong.json()["detail"][0]["field"] == "header.x-csrf-token"
    token = {"X-CSRF-Token": session["csrf_token"]}
    elsewhere = client.post("/v1/feedstocks", json=FEEDSTOCK, headers=with_cookie(
        cookie, Origin="https://evil.example", **token))
    assert elsewhere.status_code == 403
    assert elsewhere.json()["detail"][0]["field"] == "header.origin"
    assert client.get("/v1/feedstocks", headers=admin).json() == []  # nothing refused was done
    done = client.post("/v1/feedstocks", json=FEEDSTOCK,
                       headers=with_cookie(cookie, Origin=OWN_ORIGIN, **token))
    assert done.status_code == 201, done.text


def test_a_bearer_key_wins_and_needs_no_csrf_token(client: TestClient, admin: dict[str, str],
                                                   reader: dict[str, str]) -> None:
    cookie, _ = sign_in(client, reader)
    r = client.post("/v1/feedstocks", json=FEEDSTOCK, headers=with_cookie(cookie, **admin))
    assert r.status_code == 201
    assert client.get("/v1/session", headers=admin).status_code == 401  # a key is no session


def test_sign_out_ends_the_session(client: TestClient, operator: dict[str, str]) -> None:
    cookie, session = sign_in(client, operator)
    no_token = client.delete("/v1/session", headers=with_cookie(cookie))
    assert no_token.status_code == 403
    r = client.delete("/v1/session", headers=with_cookie(
        cookie, **{"X-CSRF-Token": session["csrf_token"]}))
    assert r.status_code == 204
    assert 'plugwatch_session=""' in r.headers["set-cookie"] or "max-age=0" in r.headers[
        "set-cookie"].lower()
    after = client.get("/v1/feeders", headers=with_cookie(cookie))
    assert after.status_code == 401 and "signed out" in after.json()["detail"]


def test_revoking_the_key_ends_its_sessions(client: TestClient, admin: dict[str, str],
                                            operator: dict[str, str]) -> None:
    cookie, session = sign_in(client, operator)
    assert client.post(f"/v1/keys/{session['key_id']}/revoke", headers=admin).status_code == 200
    r = client.get("/v1/session", headers=with_cookie(cookie))
    assert r.status_code == 401 and "revoked" in r.json()["detail"]


def test_a_session_never_outlives_its_key(client: TestClient, admin: dict[str, str]) -> None:
    ends = datetime.now(UTC) + timedelta(seconds=90)
    made = client.post("/v1/keys", headers=admin, json={"name": "short", "scopes": ["read"],
                                                        "expires_at": ends.isoformat()})
    r = client.post("/v1/session", json={"api_key": made.json()["key"]})
    assert r.status_code == 201
    assert abs(datetime.fromisoformat(r.json()["expires_at"]) - ends) < timedelta(seconds=1)
    assert any(p.strip().lower().startswith("max-age=") and int(p.split("=")[1]) <= 90
               for p in r.headers["set-cookie"].split(";"))


def test_an_expired_session_is_401(client: TestClient, settings: Settings,
                                   reader: dict[str, str]) -> None:
    cookie, _ = sign_in(client, reader)
    engine = make_engine(settings.resolved_database_url)
    with session_factory(engine)() as session:
        session.execute(update(WebSessionRow).values(expires_us=now_us() - 1))
        session.commit()
    engine.dispose()
    r = client.get("/v1/feeders", headers=with_cookie(cookie))
    assert r.status_code == 401 and "expired" in r.json()["detail"]


def test_a_forged_cookie_is_401(client: TestClient, reader: dict[str, str]) -> None:
    cookie, _ = sign_in(client, reader)
    token, _, signature = cookie.rpartition(".")
    for forged in (token, f"{token}.{signature[::-1]}", f"{token[::-1]}.{signature}", "x"):
        assert client.get("/v1/feeders", headers=with_cookie(forged)).status_code == 401


def test_a_read_session_cannot_shelve(client: TestClient, admin: dict[str, str],
                                      settings: Settings) -> None:
    reader = make_key(settings, "read")
    cookie, session = sign_in(client, reader)
    r = client.post("/v1/alarms/1/seizure_torque_high/shelve",
                    json={"reason": "maintenance", "duration_s": 600},
                    headers=with_cookie(cookie, **{"X-CSRF-Token": session["csrf_token"]}))
    assert r.status_code == 403 and "operate" in r.json()["detail"]


def test_a_long_lived_request_learns_that_its_key_or_session_ended(
        client: TestClient, settings: Settings, admin: dict[str, str],
        operator: dict[str, str]) -> None:
    from service import sessions  # only here: the domain check the event stream asks at pings

    cookie, session = sign_in(client, operator)
    engine = make_engine(settings.resolved_database_url)
    factory = session_factory(engine)

    def valid(session_id: int | None) -> bool:
        with factory() as db:
            return sessions.still_valid(db, session["key_id"], session_id)

    with factory() as db:
        web_id = db.scalars(select(WebSessionRow.id)).one()
    assert valid(None) and valid(web_id)
    client.delete("/v1/session", headers=with_cookie(cookie, **{
        "X-CSRF-Token": session["csrf_token"]}))
    assert valid(None) and not valid(web_id)
    client.post(f"/v1/keys/{session['key_id']}/revoke", headers=admin)
    assert not valid(None)
    engine.dispose()


def test_sessions_that_ended_a_day_ago_are_forgotten_at_the_next_sign_in(
        client: TestClient, settings: Settings, reader: dict[str, str]) -> None:
    sign_in(client, reader)
    sign_in(client, reader)
    engine = make_engine(settings.resolved_database_url)
    with session_factory(engine)() as session:
        first, second = session.scalars(select(WebSessionRow.id).order_by(WebSessionRow.id))
        session.execute(update(WebSessionRow).where(WebSessionRow.id == first)
                        .values(expires_us=now_us() - 2 * 86_400_000_000))
        session.execute(update(WebSessionRow).where(WebSessionRow.id == second)
                        .values(revoked_us=now_us() - 3_600_000_000))  # an hour: kept
        session.commit()
    sign_in(client, reader)
    with session_factory(engine)() as session:
        kept = list(session.scalars(select(WebSessionRow.id).order_by(WebSessionRow.id)))
    engine.dispose()
    assert first not in kept and second in kept and len(kept) == 2
