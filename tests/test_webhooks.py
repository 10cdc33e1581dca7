"""Webhooks: signing, payloads, the outbox and its dispatcher against a real HTTP receiver on
127.0.0.1, on SQLite and PostgreSQL, the standalone worker under SIGKILL, and the API."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from email.utils import format_datetime
from pathlib import Path
from typing import Any
from uuid import uuid4

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select, update
from standardwebhooks.webhooks import Webhook

from conftest import LOOPBACK_RECEIVERS
from core.clock import now_us
from receiver import LOOPBACK, Answer, Received, Receiver
from served import database
from service.api.webhook_routes import router
from service.db import make_engine, session_factory, upgrade
from service.tables import DeliveryAttemptRow, OutboxRow, SubscriptionRow
from service.webhooks.dispatcher import (
    DispatchConfig,
    Dispatcher,
    retry_after_s,
    retry_delay_s,
)
from service.webhooks.outbox import enqueue, matches
from service.webhooks.payloads import ZERO_TIME, fingerprint, render
from service.webhooks.signing import SignatureError, generate_secret, sign, verify

ROOT = Path(__file__).resolve().parents[1]
FAST = DispatchConfig(timeout_s=5.0, schedule_s=(0.05, 0.05, 0.05, 0.05), lease_s=5.0,
                      destinations=LOOPBACK,
                      poll_interval_s=0.02)


def event(feeder_id: int = 1, rule: str = "seizure_torque_high", transition: str = "activated",
          active: bool = True, priority: str = "high", **extra: Any) -> dict[str, Any]:
    """An alarm transition as the engine produces it."""
    return {"type": "alarm.transition", "event_id": "evt_" + uuid4().hex,
            "time": "2026-12-13T07:00:00.123000Z",
            "feeder": {"id": feeder_id, "name": f"feeder {feeder_id}"},
            "alarm": {"rule": rule, "title": "Screw torque high", "category": "seizure",
                      "priority": priority},
            "transition": transition, "state": "unacknowledged" if active else "normal",
            "active": active, "value": 1900.0, "limit": 1748.0,
            "message": "screw torque 1900 N·m above 80 % of rated 2185 N·m",
            "active_since": "2026-12-13T06:59:58Z" if active else None, "actor": "engine",
            **extra}


# ------------------------------------------------------------------------------ signing


def test_signature_matches_the_standard_webhooks_test_vector() -> None:
    """The vector of the spec's reference libraries: standard-webhooks/standard-webhooks,
    libraries/python/tests/test_webhooks.py::test_sign_function (the same key, id, timestamp,
    payload and signature appear in the JavaScript, Go and other libraries' tests)."""
    secret = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw"
    msg_id, stamp_s, body = "msg_p5jXN8AQM9LWM0D4loKWxJek", 1614265330, b'{"test": 2432232314}'
    expected = "v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE="
    assert sign(secret, msg_id, stamp_s, body) == expected
    headers = {"webhook-id": msg_id, "webhook-timestamp": str(stamp_s),
               "webhook-signature": "v1,bm90IGl0 " + expected}  # rotation: any one may match
    verify(secret, headers, body, now_s=stamp_s + 10)
    with pytest.raises(SignatureError, match="no matching"):
        verify(secret, headers, body + b" ", now_s=stamp_s)
    with pytest.raises(SignatureError, match="tolerance"):
        verify(secret, headers, body, now_s=stamp_s + 301)
    with pytest.raises(SignatureError, match="missing"):
        verify(secret, {"webhook-id": msg_id}, body, now_s=stamp_s)


def test_generated_secrets_are_32_random_bytes_and_verify_with_the_reference_library() -> None:
    secrets = {generate_secret() for _ in range(20)}
    assert len(secrets) == 20
    for secret in secrets:
        assert secret.startswith("whsec_")
        assert len(base64.b64decode(secret.removeprefix("whsec_"))) == 32
    secret, body, stamp_s = secrets.pop(), b'{"a":1}', int(time.time())
    headers = {"webhook-id": "msg_1", "webhook-timestamp": str(stamp_s),
               "webhook-signature": sign(secret, "msg_1", stamp_s, body)}
    assert Webhook(secret).verify(body, headers) == {"a": 1}


# ----------------------------------------------------------------------------- payloads


def test_plugwatch_payload_is_the_event_as_compact_json() -> None:
    alarm = event(value=float("nan"))
    body = render(alarm, "plugwatch", "r")
    assert ": " not in body and ", " not in body.split('"message"')[0]
    assert json.loads(body) == {**alarm, "value": None}  # JSON has no NaN
    assert "N·m" in body
    with pytest.raises(ValueError, match="unknown webhook format"):
        render(alarm, "slack", "r")


def test_alertmanager_payload_has_the_documented_v4_shape() -> None:
    """Fields of the webhook_config section of prometheus.io/docs/alerting/latest/
    configuration/ (version "4", groupKey, truncatedAlerts, status, receiver, groupLabels,
    commonLabels, commonAnnotations, externalURL, alerts[status, labels, annotations,
    startsAt, endsAt, generatorURL, fingerprint])."""
    firing = json.loads(render(event(), "alertmanager", "plugwatch-webhook-1",
                               external_url="https://plugwatch.example/"))
    assert set(firing) == {"version", "groupKey", "truncatedAlerts", "status", "receiver",
                           "groupLabels", "commonLabels", "commonAnnotations", "externalURL",
                           "alerts"}
    assert (firing["version"], firing["status"], firing["truncatedAlerts"]) == ("4", "firing", 0)
    assert firing["receiver"] == "plugwatch-webhook-1"
    assert firing["externalURL"] == "https://plugwatch.example"
    assert firing["groupKey"] == '{}:{alertname="seizure_torque_high", feeder_id="1"}'
    (alert,) = firing["alerts"]
    assert set(alert) == {"status", "labels", "annotations", "startsAt", "endsAt",
                          "generatorURL", "fingerprint"}
    assert alert["labels"] == {"alertname": "seizure_torque_high", "feeder": "feeder 1",
                               "feeder_id": "1", "severity": "high", "category": "seizure"}
    assert alert["annotations"] == {"summary": "Screw torque high",
                                    "description": event()["message"]}
    assert (alert["startsAt"], alert["endsAt"]) == ("2026-12-13T06:59:58Z", ZERO_TIME)
    assert alert["generatorURL"] == "https://plugwatch.example/v1/feeders/1/status"
    assert firing["commonLabels"] == alert["labels"]

    resolved = json.loads(render(event(transition="returned_to_normal", active=False,
                                       priority="critical"), "alertmanager", "r"))
    (back,) = resolved["alerts"]
    assert resolved["status"] == back["status"] == "resolved"
    assert back["endsAt"] == "2026-12-13T07:00:00.123000Z"
    assert back["fingerprint"] == alert["fingerprint"]  # the same alarm, whatever changed
    assert len(alert["fingerprint"]) == 16 and int(alert["fingerprint"], 16) >= 0
    other = json.loads(render(event(feeder_id=2), "alertmanager", "r"))["alerts"][0]
    assert other["fingerprint"] != alert["fingerprint"]


def test_fingerprint_is_alertmanagers_label_set_hash() -> None:
    """Vectors of prometheus/common model/signature_test.go (TestMetricToFingerprint):
    LabelSet.Fingerprint, which Alertmanager sends as the alert's fingerprint."""
    assert fingerprint({}) == f"{14695981039346656037:016x}"
    assert fingerprint({"name": "garland, briggs", "fear": "love is not enough"}) == \
        f"{5799056148416392346:016x}"


def test_filters_match_on_every_listed_facet() -> None:
    alarm = event(feeder_id=3, priority="critical", transition="re_alarm")
    assert matches({}, alarm) and matches(None, alarm)
    assert matches({"feeder_ids": [3, 4], "rules": [], "priorities": ["critical"]}, alarm)
    assert not matches({"feeder_ids": [4]}, alarm)
    assert not matches({"rules": ["blowback_pressure_drop"]}, alarm)
    assert not matches({"priorities": ["low"]}, alarm)
    assert not matches({"transitions": ["activated"]}, alarm)


# ------------------------------------------------------------------- outbox, dispatcher


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    made = make_engine(db_url)
    yield made
    made.dispose()


@pytest.fixture
def dispatcher(engine: Engine) -> Iterator[Dispatcher]:
    with Dispatcher(engine, FAST) as made:
        yield made


def subscribe(engine: Engine, url: str, fmt: str = "plugwatch",
              filters: dict[str, Any] | None = None, enabled: bool = True) -> tuple[int, str]:
    """A subscription row: its id and secret."""
    with session_factory(engine)() as session:
        row = SubscriptionRow(url=url, secret=generate_secret(), format=fmt,
                              filters=filters or {}, enabled=enabled, created_us=now_us())
        session.add(row)
        session.commit()
        return row.id, row.secret


def publish(engine: Engine, *events: dict[str, Any]) -> int:
    """Enqueue ``events`` as the alarm engine does, one transaction per transition."""
    count = 0
    for item in events:
        with engine.begin() as conn:
            count += enqueue(conn, item)
    return count


def outbox(engine: Engine) -> list[Any]:
    with engine.connect() as conn:
        return list(conn.execute(select(OutboxRow).order_by(OutboxRow.id)))


def attempt_count(engine: Engine) -> int:
    with engine.connect() as conn:
        return conn.execute(select(func.count()).select_from(DeliveryAttemptRow)).scalar_one()


def drain(dispatcher: Dispatcher, done: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, "the outbox did not drain in time"
        if dispatcher.run_once() == 0:
            time.sleep(0.01)


def statuses(engine: Engine) -> list[str]:
    return [r.status for r in outbox(engine)]


def all_final(engine: Engine) -> Callable[[], bool]:
    return lambda: all(s in ("delivered", "dead", "disabled") for s in statuses(engine))


def failing(times: int, status: int = 500, headers: dict[str, str] | None = None,
            ) -> Callable[[Received, int], Answer]:
    """Answer ``status`` to the first ``times`` requests, then 200."""
    return lambda _r, i: (status, headers or {}, b"no") if i < times else (200, {}, b"ok")


def test_enqueue_writes_one_row_per_matching_enabled_subscription(engine: Engine) -> None:
    everything, _ = subscribe(engine, "http://127.0.0.1:9/a")
    critical, _ = subscribe(engine, "http://127.0.0.1:9/b", "alertmanager",
                            {"priorities": ["critical"]})
    subscribe(engine, "http://127.0.0.1:9/c", filters={"feeder_ids": [7]})
    subscribe(engine, "http://127.0.0.1:9/d", enabled=False)
    assert publish(engine, event(priority="critical"), event(priority="low")) == 3
    rows = outbox(engine)
    assert [r.subscription_id for r in rows] == [everything, critical, everything]
    assert all(r.status == "pending" and r.attempts == 0 and r.ordering_key ==
               "1:seizure_torque_high" and r.message_id.startswith("msg_") for r in rows)
    assert len({r.message_id for r in rows}) == 3 and len(rows[0].message_id) == 36
    assert json.loads(rows[1].body)["version"] == "4"
    assert json.loads(rows[0].body)["alarm"]["priority"] == "critical"


def test_rolled_back_transition_leaves_no_message(engine: Engine) -> None:
    subscribe(engine, "http://127.0.0.1:9/a")
    with pytest.raises(RuntimeError), engine.begin() as conn:
        enqueue(conn, event())
        raise RuntimeError("the transition failed")
    assert outbox(engine) == []


def test_delivery_is_signed_and_verifies_at_the_receiver(engine: Engine,
                                                         dispatcher: Dispatcher) -> None:
    with Receiver() as receiver:
        _, secret = subscribe(engine, receiver.url)
        publish(engine, event())
        assert dispatcher.run_once() == 1
    (request,) = receiver.requests
    (row,) = outbox(engine)
    assert request.method == "POST" and request.path == "/hook"
    assert Webhook(secret).verify(request.body, request.headers)["event_id"].startswith("evt_")
    verify(secret, request.headers, request.body)
    assert request.message_id == row.message_id
    assert request.headers["content-type"] == "application/json"
    assert request.headers["user-agent"] == "PlugWatch-Webhooks/1"
    assert abs(int(request.headers["webhook-timestamp"]) - time.time()) < 5
    assert request.body == row.body.encode()
    assert (row.status, row.attempts, row.last_status) == ("delivered", 1, 200)
    assert row.delivered_us is not None and attempt_count(engine) == 1


def test_retries_keep_the_webhook_id_until_delivered(engine: Engine,
                                                     dispatcher: Dispatcher) -> None:
    with Receiver(failing(3)) as receiver:
        _, secret = subscribe(engine, receiver.url)
        publish(engine, event())
        drain(dispatcher, all_final(engine))
    (row,) = outbox(engine)
    assert (row.status, row.attempts, row.last_status) == ("delivered", 4, 200)
    assert [r.message_id for r in receiver.requests] == [row.message_id] * 4
    for request in receiver.requests:  # each attempt is signed afresh, all verify
        Webhook(secret).verify(request.body, request.headers)
    with engine.connect() as conn:
        log = list(conn.execute(select(DeliveryAttemptRow).order_by(DeliveryAttemptRow.id)))
    assert [(a.attempt, a.status_code) for a in log] == [(1, 500), (2, 500), (3, 500), (4, 200)]
    assert log[0].error == "HTTP 500: no" and all(a.duration_ms >= 0 for a in log)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_receiver_down_then_up_is_delivered(engine: Engine) -> None:
    port = free_port()
    _, secret = subscribe(engine, f"http://127.0.0.1:{port}/hook")
    publish(engine, event())
    config = DispatchConfig(timeout_s=2.0, schedule_s=(0.05,) * 20, poll_interval_s=0.02,
                            destinations=LOOPBACK)
    with Dispatcher(engine, config) as dispatcher:
        for _ in range(3):  # nothing listening
            assert dispatcher.run_once() == 1
            time.sleep(0.07)
        (row,) = outbox(engine)
        assert (row.status, row.attempts, row.last_status) == ("pending", 3, None)
        assert row.last_error == "connection failed (refused, unreachable or reset)"
        assert str(port) not in row.last_error  # no port, no address: nothing mapped inside
        with Receiver(port=port) as receiver:
            drain(dispatcher, all_final(engine))
    assert outbox(engine)[0].status == "delivered"
    assert len(receiver.requests) == 1
    Webhook(secret).verify(receiver.requests[0].body, receiver.requests[0].headers)


def test_a_timeout_is_a_failed_attempt(engine: Engine) -> None:
    def slow_first(_request: Received, index: int) -> Answer:
        if index == 0:
            time.sleep(1.0)
        return 200, {}, b"ok"

    config = DispatchConfig(timeout_s=0.3, schedule_s=(0.05,), poll_interval_s=0.02,
                            destinations=LOOPBACK)
    with Receiver(slow_first) as receiver, Dispatcher(engine, config) as dispatcher:
        subscribe(engine, receiver.url)
        publish(engine, event())
        dispatcher.run_once()
        (row,) = outbox(engine)
        assert (row.status, row.last_status) == ("pending", None)
        assert (row.last_error or "").startswith("timeout after 0.3 s")
        drain(dispatcher, all_final(engine))
    assert outbox(engine)[0].status == "delivered"


def test_410_gone_disables_the_subscription(engine: Engine, dispatcher: Dispatcher) -> None:
    with Receiver(lambda _r, _i: (410, {}, b"gone")) as receiver:
        gone, _ = subscribe(engine, receiver.url)
        publish(engine, event(), event(rule="blowback_pressure_drop"))
        # the first 410 may disable the second message before it is sent: 1 or 2 requests
        drain(dispatcher, lambda: statuses(engine) == ["disabled", "disabled"])
        assert 1 <= len(receiver.requests) <= 2
        assert dispatcher.run_once() == 0
    with session_factory(engine)() as session:
        sub = session.get(SubscriptionRow, gone)
        assert sub is not None and not sub.enabled
        assert "410 Gone" in (sub.disabled_reason or "")
    assert statuses(engine) == ["disabled", "disabled"]
    assert publish(engine, event()) == 0  # no new messages for it


def test_retry_after_is_honoured_when_longer(engine: Engine, dispatcher: Dispatcher) -> None:
    later = format_datetime(datetime.fromtimestamp(time.time() + 4, UTC), usegmt=True)
    answers: dict[int, Answer] = {1: (503, {"retry-after": "3"}, b""),
                                  2: (429, {"retry-after": later}, b""),
                                  3: (503, {"retry-after": "0"}, b"")}
    with Receiver(lambda r, _i: answers[r.json()["feeder"]["id"]]) as receiver:
        subscribe(engine, receiver.url)
        publish(engine, *[event(feeder_id=f) for f in answers])
        assert dispatcher.run_once() == 3
        time.sleep(0.1)
        assert dispatcher.run_once() == 1  # only feeder 3: its 0 s is shorter than 0.05 s
    with engine.connect() as conn:
        sent_us = {a.outbox_id: a.sent_us for a in conn.execute(
            select(DeliveryAttemptRow).where(DeliveryAttemptRow.attempt == 1))}
    wait_s = {r.ordering_key: (r.next_attempt_us - sent_us[r.id]) / 1e6 for r in outbox(engine)}
    assert 3.0 <= wait_s["1:seizure_torque_high"] < 3.5
    assert 2.9 < wait_s["2:seizure_torque_high"] < 4.5  # an HTTP-date has 1 s resolution
    assert wait_s["3:seizure_torque_high"] < 0.5


def test_retry_after_and_schedule_arithmetic() -> None:
    now_s = 1_800_000_000.0
    assert retry_after_s("120", now_s) == 120.0
    in_30_s = format_datetime(datetime.fromtimestamp(now_s + 30, UTC), usegmt=True)
    assert retry_after_s(in_30_s, now_s) == pytest.approx(30.0)
    assert retry_after_s("Wed, 21 Oct 2015 07:28:00 GMT", now_s) == 0.0
    assert retry_after_s("soon", now_s) is None and retry_after_s(None, now_s) is None
    config = DispatchConfig(schedule_s=(1, 5, 30), jitter_fraction=0.2)
    rng = random.Random(1)
    delays = [retry_delay_s(n, config, None, rng) for n in (1, 2, 3)]
    assert [round(d or 0, 1) for d in delays] != [1.0, 5.0, 30.0]  # jittered
    assert [(d or 0) / b for d, b in zip(delays, (1, 5, 30), strict=True)] == \
        pytest.approx([1.0] * 3, abs=0.2)
    assert retry_delay_s(4, config, None, rng) is None
    assert retry_delay_s(1, config, 600.0, rng) == 600.0
    assert retry_delay_s(3, config, 1e9, rng) == config.max_retry_after_s


def test_redirects_are_not_followed(engine: Engine, dispatcher: Dispatcher) -> None:
    with Receiver() as target:
        redirect = {"location": target.url}
        with Receiver(lambda _r, _i: (302, redirect, b"")) as receiver:
            subscribe(engine, receiver.url)
            publish(engine, event())
            assert dispatcher.run_once() == 1
    (row,) = outbox(engine)
    assert (row.status, row.attempts, row.last_status) == ("pending", 1, 302)
    assert "not followed" in (row.last_error or "")
    assert target.requests == [] and len(receiver.requests) == 1


def test_one_alarm_stays_in_order_across_retries_and_others_go_on(
        engine: Engine, dispatcher: Dispatcher) -> None:
    sequence = ["activated", "acknowledged", "returned_to_normal", "cleared"]

    def flaky_first_alarm(request: Received, _index: int) -> Answer:
        body = request.json()
        first = body["feeder"]["id"] == 1 and body["transition"] == "activated"
        tries = sum(1 for r in receiver.requests if r.message_id == request.message_id)
        return (500, {}, b"") if first and tries <= 2 else (200, {}, b"ok")

    with Receiver(flaky_first_alarm) as receiver:
        subscribe(engine, receiver.url)
        publish(engine, *[event(transition=t) for t in sequence],
                event(feeder_id=2, transition="activated"))
        assert dispatcher.run_once() == 2  # each alarm's head, not the rest of alarm 1
        assert [r.json()["feeder"]["id"] for r in receiver.requests] in ([1, 2], [2, 1])
        assert statuses(engine)[-1] == "delivered"  # alarm 2 did not wait for alarm 1
        drain(dispatcher, all_final(engine))
    alarm_1 = [r for r in receiver.requests if r.json()["feeder"]["id"] == 1]
    assert [r.json()["transition"] for r in alarm_1] == [sequence[0]] * 3 + sequence[1:]
    assert statuses(engine) == ["delivered"] * 5


def test_dead_letter_after_the_schedule(engine: Engine, dispatcher: Dispatcher) -> None:
    with Receiver(lambda r, _i: (500, {}, b"") if r.json()["transition"] == "activated"
                  else (200, {}, b"ok")) as receiver:
        subscribe(engine, receiver.url)
        publish(engine, event(), event(transition="acknowledged"))
        drain(dispatcher, all_final(engine))
    first, second = outbox(engine)
    assert (first.status, first.attempts, first.last_status) == ("dead", 5, 500)
    assert second.status == "delivered"  # a dead letter does not block its alarm forever
    assert len(receiver.requests) == 6 and attempt_count(engine) == 6
    assert dispatcher.run_once() == 0


def test_a_subscription_deleted_during_an_attempt_is_no_error(engine: Engine,
                                                              dispatcher: Dispatcher) -> None:
    def delete_it(_request: Received, _index: int) -> Answer:
        with session_factory(engine)() as session:
            session.delete(session.get(SubscriptionRow, sub))
            session.commit()
        return 200, {}, b"ok"

    with Receiver(delete_it) as receiver:
        sub, _ = subscribe(engine, receiver.url)
        publish(engine, event())
        assert dispatcher.run_once() == 1
    assert outbox(engine) == [] and attempt_count(engine) == 0


def test_two_dispatchers_share_one_outbox_exactly_once(engine: Engine) -> None:
    with Receiver() as receiver:
        subscribe(engine, receiver.url)
        alarms = [event(feeder_id=f, transition=t) for t in ("activated", "acknowledged",
                                                              "returned_to_normal", "cleared")
                  for f in range(50)]
        with engine.begin() as conn:
            assert sum(enqueue(conn, e) for e in alarms) == 200
        counts: list[int] = []
        deadline_s = time.monotonic() + 20

        def work() -> None:
            attempted = 0
            with Dispatcher(engine, FAST) as mine:
                while set(statuses(engine)) != {"delivered"}:
                    assert time.monotonic() < deadline_s
                    attempted += mine.run_once()
            counts.append(attempted)

        workers = [threading.Thread(target=work) for _ in range(2)]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
    ids = [r.message_id for r in receiver.requests]
    assert len(ids) == len(set(ids)) == 200
    assert sum(counts) == 200 and min(counts) > 0, counts
    assert statuses(engine) == ["delivered"] * 200 and attempt_count(engine) == 200
    by_feeder: dict[int, list[str]] = {}
    for request in receiver.requests:
        body = request.json()
        by_feeder.setdefault(body["feeder"]["id"], []).append(body["transition"])
    assert all(seq == ["activated", "acknowledged", "returned_to_normal", "cleared"]
               for seq in by_feeder.values())


# ----------------------------------------------------------------- the standalone worker


def start_worker(db_url: str, log_path: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PLUGWATCH_DATABASE_URL": db_url,
           "PLUGWATCH_WEBHOOK_ALLOW_PRIVATE": LOOPBACK_RECEIVERS}
    args = ["--lease-s", "1.5", "--timeout-s", "20", "--schedule-s", "0.05,0.05,0.05",
            "--poll-interval-s", "0.05"]
    with log_path.open("ab") as log:
        return subprocess.Popen([sys.executable, "-m", "cli", "dispatch", *args],
                                cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)


def test_sigkilled_worker_loses_nothing(db_url: str, engine: Engine, tmp_path: Path) -> None:
    first_arrived, release = threading.Event(), threading.Event()

    def block_first(_request: Received, index: int) -> Answer:
        if index == 0:
            first_arrived.set()
            release.wait(30)
        return 200, {}, b"ok"

    transitions = ["activated", "acknowledged", "returned_to_normal", "cleared"]
    log_path = tmp_path / "worker.log"
    with Receiver(block_first) as receiver:
        subscribe(engine, receiver.url)
        publish(engine, *[event(feeder_id=f, transition=t) for f in (1, 2, 3)
                          for t in transitions])
        worker = start_worker(db_url, log_path)
        try:
            assert first_arrived.wait(15), log_path.read_text()
            stuck = receiver.requests[0].json()["feeder"]["id"]
            others = 8  # the other alarms' messages go on while one is stuck
            assert receiver.wait_for(lambda rs: len(rs) >= 1 + others, 15), log_path.read_text()
            assert {r.json()["feeder"]["id"] for r in receiver.requests[1:]} == \
                {1, 2, 3} - {stuck}
        finally:
            worker.send_signal(signal.SIGKILL)
            worker.wait(10)
            release.set()
        assert worker.returncode == -signal.SIGKILL
        successor = start_worker(db_url, log_path)
        try:
            assert receiver.wait_for(lambda rs: len({r.message_id for r in rs}) == 12, 20), \
                log_path.read_text()
            deadline = time.monotonic() + 10
            while set(statuses(engine)) != {"delivered"}:
                assert time.monotonic() < deadline, statuses(engine)
                time.sleep(0.05)
        finally:
            successor.send_signal(signal.SIGTERM)
            assert successor.wait(10) == 0, log_path.read_text()
    bodies: dict[str, set[bytes]] = {}
    for request in receiver.requests:
        bodies.setdefault(request.message_id, set()).add(request.body)
    assert len(bodies) == 12 and all(len(b) == 1 for b in bodies.values())
    assert len({next(iter(b)) for b in bodies.values()}) == 12  # no event under two ids
    repeated = [m for m in bodies if sum(r.message_id == m for r in receiver.requests) > 1]
    assert receiver.requests[0].message_id in repeated  # the one in flight when killed
    first_seen: dict[int, list[str]] = {}
    for request in receiver.requests:
        body = request.json()
        seen = first_seen.setdefault(body["feeder"]["id"], [])
        if body["transition"] not in seen:
            seen.append(body["transition"])
    assert first_seen == {1: transitions, 2: transitions, 3: transitions}


# --------------------------------------------------------------------------------- API


@pytest.fixture
def api(client: TestClient) -> TestClient:
    """The app with the webhook routes (included here until create_app includes them)."""
    paths = {getattr(r, "path", "") for r in client.app.routes}  # type: ignore[attr-defined]
    if "/v1/webhooks" not in paths:
        client.app.include_router(router)  # type: ignore[attr-defined]
    return client


def test_api_creates_lists_updates_and_deletes_subscriptions(
        api: TestClient, admin: dict[str, str]) -> None:
    made = api.post("/v1/webhooks", headers=admin, json={
        "url": "https://alerts.example/hook", "format": "alertmanager",
        "filters": {"priorities": ["critical", "high"]}})
    assert made.status_code == 201, made.text
    body = made.json()
    assert body["secret"].startswith("whsec_")
    assert len(base64.b64decode(body["secret"].removeprefix("whsec_"))) == 32
    assert body["filters"] == {"feeder_ids": [], "rules": [], "priorities": ["critical", "high"],
                               "transitions": []}
    listed = api.get("/v1/webhooks", headers=admin)
    assert listed.status_code == 200 and [w["id"] for w in listed.json()] == [body["id"]]
    assert "secret" not in listed.json()[0]
    assert body["secret"] not in listed.text
    one = api.get(f"/v1/webhooks/{body['id']}", headers=admin).json()
    assert "secret" not in one and one["format"] == "alertmanager" and one["enabled"]
    patched = api.patch(f"/v1/webhooks/{body['id']}", headers=admin,
                        json={"format": "plugwatch", "filters": {"feeder_ids": [2]},
                              "enabled": False})
    assert patched.status_code == 200, patched.text
    assert (patched.json()["format"], patched.json()["enabled"]) == ("plugwatch", False)
    assert patched.json()["filters"]["feeder_ids"] == [2]
    again = api.patch(f"/v1/webhooks/{body['id']}", headers=admin, json={"enabled": True})
    assert again.json()["enabled"] and again.json()["disabled_reason"] is None
    assert api.delete(f"/v1/webhooks/{body['id']}", headers=admin).status_code == 204
    assert api.get(f"/v1/webhooks/{body['id']}", headers=admin).status_code == 404


def test_api_refuses_non_http_urls_and_read_keys(api: TestClient, admin: dict[str, str],
                                                 reader: dict[str, str]) -> None:
    for url in ("ftp://example.com/x", "example.com/hook", "http://"):
        bad = api.post("/v1/webhooks", headers=admin, json={"url": url})
        assert bad.status_code == 422, url
        assert bad.json()["detail"][0]["field"] == "body.url"
    bad_patch = api.patch("/v1/webhooks/1", headers=admin, json={"url": "file:///etc/passwd"})
    assert bad_patch.status_code == 422
    assert api.post("/v1/webhooks", headers=admin,
                    json={"url": "http://x.example", "format": "slack"}).status_code == 422
    denied = api.post("/v1/webhooks", headers=reader, json={"url": "https://x.example"})
    assert denied.status_code == 403
    assert api.get("/v1/webhooks", headers=reader).status_code == 403
    assert api.post("/v1/webhooks", json={"url": "https://x.example"}).status_code == 401


def test_api_delivery_log_and_replay(api: TestClient, admin: dict[str, str],
                                     reader: dict[str, str], operator: dict[str, str],
                                     settings: Any) -> None:
    engine = make_engine(settings.resolved_database_url)
    try:
        with Receiver(lambda _r, _i: (500, {}, b"down")) as receiver:
            made = api.post("/v1/webhooks", headers=admin, json={"url": receiver.url}).json()
            publish(engine, event(), event(transition="acknowledged"))
            with Dispatcher(engine, FAST) as dispatcher:
                drain(dispatcher, lambda: statuses(engine)[0] == "dead")
        for not_admin in (reader, operator):  # it holds receivers' answers: admin only
            assert api.get(f"/v1/webhooks/{made['id']}/deliveries",
                           headers=not_admin).status_code == 403
        log = api.get(f"/v1/webhooks/{made['id']}/deliveries", headers=admin)
        assert log.status_code == 200, log.text
        newest, oldest = log.json()
        assert newest["id"] > oldest["id"]
        assert (oldest["status"], oldest["attempts"], oldest["last_status"]) == ("dead", 5, 500)
        assert oldest["last_error"] == "HTTP 500: down"
        assert [a["status_code"] for a in oldest["attempt_log"]] == [500] * 5
        assert [a["attempt"] for a in oldest["attempt_log"]] == [1, 2, 3, 4, 5]
        assert oldest["next_attempt_at"] is None and newest["status"] == "pending"
        denied = api.post(f"/v1/webhooks/deliveries/{oldest['id']}/replay", headers=reader)
        assert denied.status_code == 403
        busy = api.post(f"/v1/webhooks/deliveries/{newest['id']}/replay", headers=admin)
        assert busy.status_code == 409
        assert api.post("/v1/webhooks/deliveries/999999/replay",
                        headers=admin).status_code == 404

        with engine.begin() as conn:  # the receiver is fixed: let the log show a success
            conn.execute(update(OutboxRow).where(OutboxRow.id == newest["id"])
                         .values(status="delivered"))
        with Receiver() as fixed:
            api.patch(f"/v1/webhooks/{made['id']}", headers=admin, json={"url": fixed.url})
            replayed = api.post(f"/v1/webhooks/deliveries/{oldest['id']}/replay",
                                headers=admin)
            assert replayed.status_code == 200, replayed.text
            assert (replayed.json()["status"], replayed.json()["attempts"]) == ("pending", 0)
            with Dispatcher(engine, FAST) as dispatcher:
                assert dispatcher.run_once() == 1
        assert [r.message_id for r in fixed.requests] == [oldest["message_id"]]
        after = api.get(f"/v1/webhooks/{made['id']}/deliveries", headers=admin).json()
        assert after[1]["status"] == "delivered" and len(after[1]["attempt_log"]) == 6
    finally:
        engine.dispose()


# ------------------------------------------------------------------------------ wake-up

SLOW_POLL = DispatchConfig(timeout_s=5.0, lease_s=5.0, destinations=LOOPBACK,
                           poll_interval_s=30.0)
"""A poll so long that a message arriving within ARRIVAL_S was announced by its commit"""
ARRIVAL_S = 10.0


def running(dispatcher: Dispatcher, stop: threading.Event) -> threading.Thread:
    """``dispatcher.run_forever`` in a thread, returned once it hears commits."""
    listening: list[threading.Event] = []
    thread = threading.Thread(target=dispatcher.run_forever, args=(stop,),
                              kwargs={"started": lambda w: listening.append(w.listening)})
    thread.start()
    deadline = time.monotonic() + ARRIVAL_S
    while not (listening and listening[0].is_set()):
        assert time.monotonic() < deadline, "the dispatcher never started listening"
        time.sleep(0.01)
    return thread


def at_least(count: int) -> Callable[[list[Received]], bool]:
    return lambda requests: len(requests) >= count


def settle(engine: Engine, count: int) -> None:
    """Wait until ``count`` messages are delivered, then a moment more, so the round that an
    attempt's end triggers is over and the dispatcher sleeps on its 30 s poll."""
    deadline = time.monotonic() + ARRIVAL_S
    while statuses(engine).count("delivered") < count:
        assert time.monotonic() < deadline, statuses(engine)
        time.sleep(0.01)
    time.sleep(1.0)


@contextlib.contextmanager
def woken_dispatcher(engine: Engine) -> Iterator[tuple[Receiver, threading.Thread]]:
    """A receiver subscribed to everything and a dispatcher on its 30 s poll running in a
    thread until the block ends (then stopped and joined)."""
    stop = threading.Event()
    with Receiver() as receiver, Dispatcher(engine, SLOW_POLL) as dispatcher:
        subscribe(engine, receiver.url)
        thread = running(dispatcher, stop)
        try:
            yield receiver, thread
        finally:
            stop.set()
            thread.join(10)


def test_a_commit_wakes_the_dispatcher_long_before_its_poll(engine: Engine) -> None:
    with woken_dispatcher(engine) as (receiver, thread):
        for n in range(1, 4):
            settle(engine, n - 1)
            started_s = time.monotonic()
            publish(engine, event(transition=["activated", "acknowledged", "cleared"][n - 1]))
            assert receiver.wait_for(at_least(n), ARRIVAL_S), f"message {n} waited for the poll"
            assert receiver.requests[-1].at_s - started_s < SLOW_POLL.poll_interval_s
    assert [r.json()["transition"] for r in receiver.requests] == \
        ["activated", "acknowledged", "cleared"]
    assert not thread.is_alive()


def test_an_alarm_acknowledged_through_the_session_wakes_it_too(engine: Engine) -> None:
    """Messages queued by an ORM session's commit (operator actions) wake it the same way."""
    with woken_dispatcher(engine) as (receiver, _):
        settle(engine, 0)
        with session_factory(engine)() as session:
            enqueue(session.connection(), event(transition="acknowledged"))
            session.commit()
        assert receiver.wait_for(lambda rs: len(rs) == 1, ARRIVAL_S)


def test_a_rolled_back_transaction_wakes_nobody_and_loses_nothing(engine: Engine) -> None:
    with woken_dispatcher(engine) as (receiver, _):
        settle(engine, 0)
        with pytest.raises(RuntimeError), engine.begin() as conn:
            enqueue(conn, event())
            raise RuntimeError("the transition failed")
        publish(engine, event(transition="cleared"))
        assert receiver.wait_for(lambda rs: len(rs) == 1, ARRIVAL_S)
    assert [r.json()["transition"] for r in receiver.requests] == ["cleared"]
    assert statuses(engine) == ["delivered"]


def test_a_dispatch_worker_in_another_process_is_woken_by_notify(tmp_path: Path) -> None:
    """PostgreSQL: ``plugwatch dispatch`` polling every 30 s delivers a message committed by
    this process within seconds: the NOTIFY of the outbox transaction reached it."""
    with database("postgresql", tmp_path) as url:
        upgrade(url)
        engine = make_engine(url)
        log_path = tmp_path / "worker.log"
        env = {**os.environ, "PLUGWATCH_DATABASE_URL": url,
               "PLUGWATCH_WEBHOOK_ALLOW_PRIVATE": LOOPBACK_RECEIVERS}
        try:
            with Receiver() as receiver, log_path.open("ab") as log:
                subscribe(engine, receiver.url)
                worker = subprocess.Popen([sys.executable, "-m", "cli", "dispatch",
                                           "--poll-interval-s", "30"], cwd=ROOT, env=env,
                                          stdout=log, stderr=subprocess.STDOUT)
                try:
                    deadline = time.monotonic() + 30
                    while "listening for outbox notifications" not in log_path.read_text():
                        assert time.monotonic() < deadline and worker.poll() is None, \
                            log_path.read_text()
                        time.sleep(0.05)
                    time.sleep(1.0)  # past its first round: it now sleeps on the 30 s poll
                    for n, transition in enumerate(("activated", "cleared"), 1):
                        publish(engine, event(transition=transition))
                        assert receiver.wait_for(at_least(n), ARRIVAL_S), \
                            log_path.read_text()
                        settle(engine, n)
                finally:
                    worker.send_signal(signal.SIGTERM)
                    assert worker.wait(15) == 0, log_path.read_text()
        finally:
            engine.dispose()
    assert [r.json()["transition"] for r in receiver.requests] == ["activated", "cleared"]
