"""Webhooks cannot reach inside: non-public destinations are refused when a subscription is made
(literal addresses, localhost names, credentials in the URL) and on every connection, by the
address the name resolves to, unless PLUGWATCH_WEBHOOK_ALLOW_PRIVATE names the host or network.

Connection tests use loopback only (a real receiver on 127.0.0.1): the other non-public
ranges are judged by the policy and the API, which never connect.
"""

from __future__ import annotations

import ipaddress
import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sqlalchemy import Engine, select
from test_webhooks import event

from conftest import make_key
from core.clock import now_us
from receiver import Receiver
from service.api.app import create_app
from service.db import make_engine, session_factory
from service.runtime import build_runtime
from service.settings import Settings
from service.tables import DeliveryAttemptRow, OutboxRow, SubscriptionRow
from service.webhooks.destinations import DestinationPolicy, address_kind
from service.webhooks.dispatcher import DispatchConfig, Dispatcher
from service.webhooks.outbox import enqueue
from service.webhooks.signing import generate_secret

REFUSED = {
    "127.0.0.1": "loopback", "127.1.2.3": "loopback", "169.254.169.254": "link-local",
    "10.0.0.1": "private", "172.16.5.4": "private", "192.168.1.20": "private",
    "100.64.0.1": "non-public", "224.0.0.251": "multicast", "240.0.0.1": "reserved",
    "0.0.0.0": "unspecified", "::1": "loopback", "fe80::1": "link-local", "fc00::1": "private",
    "ff02::1": "multicast", "::ffff:127.0.0.1": "loopback", "2002:a00:1::": "private",
    "64:ff9b::a9fe:a9fe": "link-local",
}
"""Address → the kind the policy names (IPv4 inside IPv6 judged as the IPv4 address)"""
PUBLIC = ("93.184.216.34", "1.1.1.1", "2606:4700:4700::1111")


@pytest.mark.parametrize(("address", "kind"), sorted(REFUSED.items()))
def test_non_public_addresses_are_refused_by_default(address: str, kind: str) -> None:
    assert address_kind(ipaddress.ip_address(address)) == kind
    reason = DestinationPolicy().refusal(address, address)
    assert reason == (f"{address} is a {kind} address; allow it with "
                      "PLUGWATCH_WEBHOOK_ALLOW_PRIVATE if the receiver lives there")
    named = DestinationPolicy().refusal("hooks.plant.example", address)
    assert named is not None and address not in named  # a name's address is not shown


@pytest.mark.parametrize("address", PUBLIC)
def test_public_addresses_pass(address: str) -> None:
    assert DestinationPolicy().refusal("hooks.example.com", address) is None


def test_the_allow_list_names_hosts_and_networks() -> None:
    policy = DestinationPolicy.parse(" receiver.plant.local., 10.20.0.0/16 ,192.168.1.20")
    assert policy.hosts == frozenset({"receiver.plant.local"})
    assert policy.refusal("RECEIVER.plant.local", "127.0.0.1") is None
    assert policy.refusal("x", "10.20.99.1") is None and policy.refusal("x", "192.168.1.20") \
        is None
    assert policy.refusal("x", "::ffff:10.20.0.1") is None
    assert policy.refusal("x", "10.21.0.1") is not None
    assert policy.refusal("x", "192.168.1.21") is not None
    with pytest.raises(ValueError, match="neither a host name nor a network"):
        DestinationPolicy.parse("10.0.0.0/8, not a host!")
    with pytest.raises(ValidationError, match="PLUGWATCH_WEBHOOK_ALLOW_PRIVATE"):
        Settings(webhook_allow_private="10.0.0.0/33")


@pytest.fixture
def strict_api(db_url: str, tmp_path: Any) -> Iterator[tuple[TestClient, dict[str, str]]]:
    """The app with the default policy (no receiver allowed inside), and an admin key."""
    settings = Settings(database_url=db_url, data_dir=tmp_path)
    runtime = build_runtime(settings)
    with TestClient(create_app(runtime)) as client:
        yield client, make_key(settings, "admin")
    runtime.close()


@pytest.mark.parametrize("url", [
    "http://127.0.0.1:8000/hook", "http://169.254.169.254/latest/meta-data/",
    "http://10.0.0.1/hook", "https://[::1]/hook", "http://[fe80::1]/hook",
    "http://[::ffff:127.0.0.1]/hook", "http://0.0.0.0/", "http://localhost:9/hook",
    "http://api.localhost/hook", "https://user:secret@hooks.example.com/x",
    "https://token@hooks.example.com/x", "http://hooks.example.com:99999/x"])
def test_the_api_refuses_inside_destinations_and_credentials(
        strict_api: tuple[TestClient, dict[str, str]], url: str) -> None:
    client, admin = strict_api
    r = client.post("/v1/webhooks", headers=admin, json={"url": url})
    assert r.status_code == 422, r.text
    (problem,) = r.json()["detail"]
    assert problem["field"] == "body.url"
    made = client.post("/v1/webhooks", headers=admin, json={"url": "https://hooks.example.com"})
    patched = client.patch(f"/v1/webhooks/{made.json()['id']}", headers=admin, json={"url": url})
    assert patched.status_code == 422 and patched.json()["detail"][0]["field"] == "body.url"


def test_an_allowed_network_may_be_subscribed(db_url: str, tmp_path: Any) -> None:
    settings = Settings(database_url=db_url, data_dir=tmp_path,
                        webhook_allow_private="10.20.0.0/16, receiver.plant.local")
    runtime = build_runtime(settings)
    with TestClient(create_app(runtime)) as client:
        admin = make_key(settings, "admin")
        for url in ("http://10.20.3.4:8080/hook", "http://receiver.plant.local/hook"):
            assert client.post("/v1/webhooks", headers=admin, json={"url": url}).status_code \
                == 201
        assert client.post("/v1/webhooks", headers=admin,
                           json={"url": "http://10.21.3.4/hook"}).status_code == 422
    runtime.close()


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    made = make_engine(db_url)
    yield made
    made.dispose()


def subscribed(engine: Engine, url: str) -> None:
    """A subscription written straight to the table (as one made before a name was rebound
    to an inside address), with one message queued."""
    with session_factory(engine)() as session:
        session.add(SubscriptionRow(url=url, secret=generate_secret(), format="plugwatch",
                                    filters={}, enabled=True, created_us=now_us()))
        session.commit()
    with engine.begin() as conn:
        enqueue(conn, event())


def attempt(engine: Engine, policy: DestinationPolicy) -> tuple[str, str | None]:
    config = DispatchConfig(schedule_s=(60.0,), destinations=policy)
    with Dispatcher(engine, config) as dispatcher:
        assert dispatcher.run_once() == 1
    with engine.connect() as conn:
        row = conn.execute(select(OutboxRow.status, OutboxRow.last_error)).one()
        attempts = conn.execute(select(DeliveryAttemptRow.error)).scalars().all()
    assert attempts == [row.last_error]
    return row.status, row.last_error


@pytest.mark.parametrize("host", ["localhost", "127.0.0.1"])
def test_the_dispatcher_refuses_inside_addresses_on_connecting(engine: Engine, host: str) -> None:
    """``localhost`` resolves to 127.0.0.1: refused on the connection itself, though nothing
    was checked when the row was written; the receiver hears nothing."""
    with Receiver() as receiver:
        subscribed(engine, f"http://{host}:{receiver.port}/hook")
        status, error = attempt(engine, DestinationPolicy())
        time.sleep(0.1)
    assert receiver.requests == []
    assert status == "pending"
    kind = "resolves to a loopback address" if host == "localhost" else "is a loopback address"
    assert error == (f"destination refused: {host} {kind}; allow it with "
                     "PLUGWATCH_WEBHOOK_ALLOW_PRIVATE if the receiver lives there")


@pytest.mark.parametrize("allowed", ["127.0.0.0/8", "localhost"])
def test_an_allowed_destination_is_delivered(engine: Engine, allowed: str) -> None:
    """Allowed by the network the name resolves to, or by the name itself."""
    with Receiver() as receiver:
        subscribed(engine, f"http://localhost:{receiver.port}/hook")
        status, error = attempt(engine, DestinationPolicy.parse(allowed))
    assert (status, error) == ("delivered", None)
    assert len(receiver.requests) == 1
