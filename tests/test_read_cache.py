"""The per-process read cache (service.read_cache): a cached prediction or status is the answer
a fresh read gives at that moment, after every kind of change; a cached key or session stops
working at once when this process revokes it, signs it out, changes its scopes or it expires,
and within the cache's TTL when another process does."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from typing import Any

import psycopg
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import make_url, select, update

from alarm_fixtures import iso
from conftest import DEMO_GEOMETRY_JSON, DRIVE_JSON, FEEDSTOCK_JSON, make_key
from core.clock import now_us, to_us
from service import read_cache
from service.alarms.engine import AlarmEngine
from service.background import Background
from service.db import make_engine, session_factory
from service.predictions import predict
from service.runtime import Runtime
from service.settings import Settings
from service.status import feeder_status
from service.tables import ApiKeyRow


def runtime_of(client: TestClient) -> Runtime:
    runtime: Runtime = client.app.state.plugwatch  # type: ignore[attr-defined]
    return runtime


def fresh_status(settings: Settings, fid: int, at: str) -> dict[str, Any]:
    """The status at ``at`` read now from the database by another engine (no cache)."""
    engine = make_engine(settings.resolved_database_url)
    with session_factory(engine)() as session:
        answer = feeder_status(session, fid, [], to_us(datetime.fromisoformat(at)))
    engine.dispose()
    return answer.model_dump(mode="json")


def fresh_prediction(settings: Settings, fid: int, at: str) -> dict[str, Any]:
    engine = make_engine(settings.resolved_database_url)
    with session_factory(engine)() as session:
        answer = predict(session, fid, to_us(datetime.fromisoformat(at))).public()
    engine.dispose()
    return answer.model_dump(mode="json")


def served(client: TestClient, reader: dict[str, str], fid: int, settings: Settings
           ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The status and prediction twice (the second time from the cache, which is checked to
    hold them); each equal to a fresh read at its time."""
    reads = runtime_of(client).reads
    answers = []
    for _ in range(2):
        status = client.get(f"/v1/feeders/{fid}/status", headers=reader)
        prediction = client.get(f"/v1/feeders/{fid}/prediction", headers=reader)
        assert status.status_code == 200 and prediction.status_code == 200, status.text
        assert reads.statuses.get(fid) is not None and reads.predictions.get(fid) is not None
        assert status.json() == fresh_status(settings, fid, status.json()["time"])
        assert prediction.json() == fresh_prediction(settings, fid, prediction.json()["at"])
        answers.append((status.json(), prediction.json()))
    return answers[-1]


def now_iso(offset_s: float = 0.0) -> str:
    return (datetime.now(UTC) + timedelta(seconds=offset_s)).isoformat()


def post_now(client: TestClient, ingester: dict[str, str], fid: int, channel: str,
             value: float, offset_s: float = -1.0) -> None:
    r = client.post("/v1/readings", headers=ingester, json={"readings": [
        {"feeder_id": fid, "time": now_iso(offset_s), "channel": channel, "value": value}]})
    assert r.status_code == 200 and r.json()["stored"] == 1, r.text


def test_a_cached_prediction_and_status_equal_fresh_reads_after_each_kind_of_change(
        client: TestClient, admin: dict[str, str], ingester: dict[str, str],
        reader: dict[str, str], calibrated: dict[str, Any], settings: Settings) -> None:
    fid = calibrated["id"]
    post_now(client, ingester, fid, "reactor_pressure_pa", 2.0e5)
    status, prediction = served(client, reader, fid, settings)
    assert status["band"] is not None and prediction["reactor_pressure_pa"] == 2.0e5

    post_now(client, ingester, fid, "reactor_pressure_pa", 3.0e5)  # a reading
    status, prediction = served(client, reader, fid, settings)
    assert prediction["reactor_pressure_pa"] == 3.0e5
    assert status["channels"]["reactor_pressure_pa"]["value"] == 3.0e5
    post_now(client, ingester, fid, "screw_torque_nm", 123.0)  # a channel the prediction skips
    status, _ = served(client, reader, fid, settings)
    assert status["channels"]["screw_torque_nm"]["value"] == 123.0

    stock = prediction["feedstock"]["id"]
    r = client.patch(f"/v1/feedstocks/{stock}", headers=admin,
                     json={"internal_friction_angle_deg": 55.0})  # the feedstock
    assert r.status_code == 200, r.text
    _, changed = served(client, reader, fid, settings)
    assert changed["result"]["torque_nm"] != prediction["result"]["torque_nm"]

    straw = client.post("/v1/feedstocks", headers=admin,
                        json={**FEEDSTOCK_JSON, "name": "straw"}).json()
    r = client.post(f"/v1/feeders/{fid}/feedstock", headers=admin,
                    json={"feedstock_id": straw["id"]})  # an assignment
    assert r.status_code == 201, r.text
    _, prediction = served(client, reader, fid, settings)
    assert prediction["feedstock"]["name"] == "straw"

    r = client.post(f"/v1/feeders/{fid}/band/freeze", headers=admin)  # the band
    assert r.status_code == 200, r.text
    status, _ = served(client, reader, fid, settings)
    assert status["band"]["frozen"]
    r = client.post(f"/v1/feeders/{fid}/calibration", headers=admin,
                    json={"start": iso(0), "end": iso(300)})  # a calibration
    assert r.status_code == 201, r.text
    served(client, reader, fid, settings)

    r = client.patch(f"/v1/feeders/{fid}", headers=admin, json={"name": "feeder B"})
    assert r.status_code == 200, r.text
    status, _ = served(client, reader, fid, settings)
    assert status["name"] == "feeder B"


def test_a_change_committed_by_another_engine_of_the_process_shows_at_once(
        client: TestClient, reader: dict[str, str], ingester: dict[str, str],
        feeder: dict[str, Any], settings: Settings) -> None:
    fid = feeder["id"]
    post_now(client, ingester, fid, "reactor_pressure_pa", 2.0e5)
    served(client, reader, fid, settings)
    engine = make_engine(settings.resolved_database_url)
    with engine.begin() as conn:  # the CLI, an adapter's own engine
        conn.exec_driver_sql(f"UPDATE feeders SET name = 'renamed' WHERE id = {fid}")
    engine.dispose()
    status, _ = served(client, reader, fid, settings)
    assert status["name"] == "renamed"


def test_a_reading_stored_ahead_of_now_ends_the_cached_answer_when_its_time_comes(
        client: TestClient, reader: dict[str, str], ingester: dict[str, str],
        feeder: dict[str, Any], settings: Settings, monkeypatch: pytest.MonkeyPatch) -> None:
    fid = feeder["id"]
    post_now(client, ingester, fid, "reactor_pressure_pa", 2.0e5)
    post_now(client, ingester, fid, "reactor_pressure_pa", 3.0e5, offset_s=60.0)
    _, prediction = served(client, reader, fid, settings)
    assert prediction["reactor_pressure_pa"] == 2.0e5
    reads = runtime_of(client).reads
    later = now_us() + 61_000_000
    monkeypatch.setattr(read_cache, "now_us", lambda: later)  # a minute passes
    assert reads.statuses.get(fid) is None and reads.predictions.get(fid) is None


def test_another_process_s_change_shows_within_the_ttl(
        client: TestClient, reader: dict[str, str], ingester: dict[str, str],
        feeder: dict[str, Any], settings: Settings, monkeypatch: pytest.MonkeyPatch) -> None:
    fid = feeder["id"]
    post_now(client, ingester, fid, "reactor_pressure_pa", 2.0e5)
    served(client, reader, fid, settings)
    with RawConnection(settings) as conn:  # not through SQLAlchemy: another process
        conn.execute(f"UPDATE feeders SET name = 'elsewhere' WHERE id = {fid}")
    held = client.get(f"/v1/feeders/{fid}/status", headers=reader).json()
    assert held["name"] == "feeder A"  # the documented bound: PLUGWATCH_CACHE_TTL_S
    stale_at = read_cache.clock_s() + settings.cache_ttl_s
    monkeypatch.setattr(read_cache, "clock_s", lambda: stale_at)
    assert client.get(f"/v1/feeders/{fid}/status", headers=reader).json()["name"] == "elsewhere"


class RawConnection:
    """A DBAPI connection of our own (no SQLAlchemy event sees its commit), committed on exit."""

    def __init__(self, settings: Settings) -> None:
        url = make_url(settings.resolved_database_url)
        if url.get_backend_name() == "sqlite":
            self.conn: Any = sqlite3.connect(str(url.database))
        else:
            self.conn = psycopg.connect(url.set(drivername="postgresql").render_as_string(
                hide_password=False))

    def __enter__(self) -> Any:
        return self.conn

    def __exit__(self, *_exc: object) -> None:
        self.conn.commit()
        self.conn.close()


# ---------------------------------------------------------------------- keys and sessions


@pytest.fixture
def cached_reader(client: TestClient, settings: Settings) -> Iterator[dict[str, str]]:
    """A read key the gate has verified (and keeps)."""
    key = make_key(settings, "read")
    verify(client, key)
    yield key


def verify(client: TestClient, headers: dict[str, str]) -> None:
    """Two requests: the first writes the key's last use (a commit, so it keeps nothing)."""
    for _ in range(2):
        assert client.get("/v1/feeders", headers=headers).status_code == 200


def key_id(settings: Settings, headers: dict[str, str]) -> int:
    prefix = headers["Authorization"].split("_")[1]
    engine = make_engine(settings.resolved_database_url)
    with engine.connect() as conn:
        found = conn.execute(select(ApiKeyRow.id).where(ApiKeyRow.prefix == prefix)).scalar_one()
    engine.dispose()
    return int(found)


def test_a_cached_key_revoked_through_the_api_is_refused_at_once(
        client: TestClient, admin: dict[str, str], cached_reader: dict[str, str],
        settings: Settings) -> None:
    r = client.post(f"/v1/keys/{key_id(settings, cached_reader)}/revoke", headers=admin)
    assert r.status_code == 200
    refused = client.get("/v1/feeders", headers=cached_reader)
    assert refused.status_code == 401 and "revoked" in refused.json()["detail"]


def test_a_cached_key_s_scope_change_in_this_process_holds_at_once(
        client: TestClient, cached_reader: dict[str, str], settings: Settings) -> None:
    assert client.post("/v1/feedstocks", headers=cached_reader,
                       json=FEEDSTOCK_JSON).status_code == 403
    engine = make_engine(settings.resolved_database_url)
    with engine.begin() as conn:
        conn.execute(update(ApiKeyRow).where(ApiKeyRow.id == key_id(settings, cached_reader))
                     .values(scopes="admin"))
    engine.dispose()
    assert client.post("/v1/feedstocks", headers=cached_reader,
                       json=FEEDSTOCK_JSON).status_code == 201


def test_a_cached_key_expires_at_its_expiry(client: TestClient, admin: dict[str, str],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    made = client.post("/v1/keys", headers=admin, json={
        "name": "short", "scopes": ["read"], "expires_at": now_iso(60)}).json()
    key = {"Authorization": f"Bearer {made['key']}"}
    verify(client, key)
    later = now_us() + 61_000_000
    for module in (read_cache, __import__("service.auth").auth):
        monkeypatch.setattr(module, "now_us", lambda: later)  # a minute passes
    refused = client.get("/v1/feeders", headers=key)
    assert refused.status_code == 401 and "expired" in refused.json()["detail"]


def test_a_cached_key_revoked_by_another_process_is_refused_within_the_ttl(
        client: TestClient, cached_reader: dict[str, str], settings: Settings,
        monkeypatch: pytest.MonkeyPatch) -> None:
    with RawConnection(settings) as conn:
        conn.execute(f"UPDATE api_keys SET revoked_us = {now_us()} "
                     f"WHERE id = {key_id(settings, cached_reader)}")
    assert client.get("/v1/feeders", headers=cached_reader).status_code == 200  # the bound
    stale_at = read_cache.clock_s() + settings.cache_ttl_s
    monkeypatch.setattr(read_cache, "clock_s", lambda: stale_at)
    assert client.get("/v1/feeders", headers=cached_reader).status_code == 401


def test_a_cached_session_ends_with_its_key_revoked_elsewhere_within_the_ttl(
        client: TestClient, settings: Settings, monkeypatch: pytest.MonkeyPatch) -> None:
    key = make_key(settings, "read")
    signed = client.post("/v1/session", json={"api_key": key["Authorization"][7:]})
    assert signed.status_code == 201, signed.text
    client.cookies.clear()
    cookie = {"Cookie": signed.headers["set-cookie"].split(";")[0]}
    verify(client, cookie)
    with RawConnection(settings) as conn:
        conn.execute(f"UPDATE api_keys SET revoked_us = {now_us()} "
                     f"WHERE id = {key_id(settings, key)}")
    stale_at = read_cache.clock_s() + settings.cache_ttl_s
    monkeypatch.setattr(read_cache, "clock_s", lambda: stale_at)
    refused = client.get("/v1/feeders", headers=cookie)
    assert refused.status_code == 401 and "revoked" in refused.json()["detail"]


def test_no_cache_with_a_ttl_of_zero() -> None:
    cache: read_cache.ReadCache[int, str] = read_cache.ReadCache(0.0)
    cache.put(1, "one", cache.mark(1))
    assert cache.get(1) is None
    kept: read_cache.ReadCache[int, str] = read_cache.ReadCache(1.0)
    generation = kept.mark(1)
    read_cache.GENERATION.bump()  # a commit while it was read
    kept.put(1, "one", generation)
    assert kept.get(1) is None
    kept.put(1, "one", kept.mark(1))
    assert kept.get(1) == "one"


def test_a_cached_read_still_checks_the_scope_and_the_query(
        client: TestClient, reader: dict[str, str], ingester: dict[str, str],
        feeder: dict[str, Any], settings: Settings) -> None:
    fid = feeder["id"]
    post_now(client, ingester, fid, "reactor_pressure_pa", 2.0e5)
    served(client, reader, fid, settings)
    for path in (f"/v1/feeders/{fid}/status", f"/v1/feeders/{fid}/prediction"):
        assert client.get(path, headers=ingester).status_code == 403
        assert client.get(path).status_code == 401
        unknown = client.get(path, headers=reader, params={"colour": "red"})
        assert unknown.status_code == 422 and unknown.json()["detail"][0]["field"] == \
            "query.colour"


def test_only_a_transaction_that_wrote_makes_cached_reads_stale(settings: Settings) -> None:
    engine = make_engine(settings.resolved_database_url)
    before = read_cache.GENERATION.value
    with engine.connect() as conn:  # the webhook dispatcher's idle poll
        conn.exec_driver_sql("SELECT count(*) FROM feeders")
        conn.commit()
    assert read_cache.GENERATION.value == before
    with engine.begin() as conn:
        conn.exec_driver_sql("UPDATE feeders SET name = name")
    engine.dispose()
    assert read_cache.GENERATION.value > before


def test_an_ingest_batch_makes_only_its_own_feeders_reads_stale(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        ingester: dict[str, str], feeder: dict[str, Any], settings: Settings) -> None:
    fid = feeder["id"]
    stock = client.get("/v1/feedstocks", headers=admin).json()[0]["id"]
    other = client.post("/v1/feeders", headers=admin, json={
        "geometry": DEMO_GEOMETRY_JSON, "drive": DRIVE_JSON, "name": "feeder B",
        "feedstock_id": stock})
    assert other.status_code == 201, other.text
    oid = other.json()["id"]
    for f in (fid, oid):
        post_now(client, ingester, f, "reactor_pressure_pa", 2.0e5)
        served(client, reader, f, settings)
    reads = runtime_of(client).reads
    post_now(client, ingester, fid, "reactor_pressure_pa", 3.0e5)
    assert reads.statuses.get(fid) is None and reads.predictions.get(fid) is None
    assert reads.statuses.get(oid) is not None and reads.predictions.get(oid) is not None
    _, prediction = served(client, reader, fid, settings)
    assert prediction["reactor_pressure_pa"] == 3.0e5


def test_the_alarm_tick_makes_only_its_feeders_reads_stale_and_only_when_it_changed_them(
        client: TestClient, admin: dict[str, str], reader: dict[str, str],
        ingester: dict[str, str], feeder: dict[str, Any], settings: Settings) -> None:
    """The wall-clock tick takes each feeder's rule-state lock once a second (on SQLite a
    no-op UPDATE): that alone must not make anything stale. A tick that raises an alarm (a
    channel silent an hour later) makes its own feeder's reads stale, never the key gate's
    cache nor another feeder's; the next reads equal fresh ones."""
    fid = feeder["id"]
    post_now(client, ingester, fid, "reactor_pressure_pa", 2.0e5)
    runtime = runtime_of(client)
    with runtime.sessions() as session:
        assert AlarmEngine.ticked(session) == [fid]
    background = Background(runtime)
    background.tick_round(AlarmEngine())  # whatever a first tick finds to do
    served(client, reader, fid, settings)
    keys_before = read_cache.GENERATION.value
    background.tick_round(AlarmEngine())  # nothing left to change: the lock alone
    assert runtime.reads.statuses.get(fid) is not None
    assert runtime.reads.predictions.get(fid) is not None
    an_hour_later = now_us() + 3_600_000_000
    with read_cache.batch_for({fid}, unseen_writes=False), runtime.sessions() as session, \
            session.begin():
        AlarmEngine().tick(session, an_hour_later, [fid])  # what tick_round does, later
    assert read_cache.GENERATION.value == keys_before  # keys, sessions, other feeders: kept
    assert runtime.reads.statuses.get(fid) is None  # the ticked feeder's: stale
    status, _ = served(client, reader, fid, settings)
    assert status["feeder_id"] == fid
