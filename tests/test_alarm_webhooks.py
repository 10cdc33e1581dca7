"""End to end on both engines: readings → seizure alarm → outbox → signed webhook at a real
receiver, in Alertmanager format (firing, then resolved), verified with the reference library."""

from __future__ import annotations

import time
from typing import Any

from fastapi.testclient import TestClient
from standardwebhooks.webhooks import Webhook

from alarm_fixtures import healthy, post
from receiver import LOOPBACK, Receiver
from service.db import make_engine
from service.webhooks.dispatcher import DispatchConfig, Dispatcher


def deliver_until(dispatcher: Dispatcher, receiver: Receiver, count: int,
                  timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(receiver.requests) < count and time.monotonic() < deadline:
        dispatcher.run_once()
        time.sleep(0.02)
    assert len(receiver.requests) >= count, f"{len(receiver.requests)} of {count} delivered"


def test_seizure_reaches_an_alertmanager_receiver_signed(client: TestClient, db_url: str,
                                                         admin: dict[str, str],
                                                         operator: dict[str, str],
                                                         ingester: dict[str, str],
                                                         calibrated: dict[str, Any]) -> None:
    fid = calibrated["id"]
    with Receiver() as receiver:
        made = client.post("/v1/webhooks", headers=admin, json={
            "url": receiver.url, "format": "alertmanager",
            "filters": {"rules": ["seizure_torque_above_model"]}})
        assert made.status_code == 201, made.text
        secret = made.json()["secret"]
        engine = make_engine(db_url)
        with Dispatcher(engine, DispatchConfig(schedule_s=(0.05, 0.05),
                                               destinations=LOOPBACK)) as dispatcher:
            post(client, ingester, fid, healthy(600, 660, factor=2.0))   # densifying plug
            deliver_until(dispatcher, receiver, 1)
            client.post(f"/v1/alarms/{fid}/seizure_torque_above_model/acknowledge",
                        headers=operator)
            post(client, ingester, fid, healthy(660, 700))               # back to normal
            deliver_until(dispatcher, receiver, 3)
        engine.dispose()
    bodies = []
    for request in receiver.requests:
        Webhook(secret).verify(request.body, request.headers)  # raises if the signature is bad
        bodies.append(request.json())
    assert [b["status"] for b in bodies] == ["firing", "firing", "resolved"]
    alerts = [b["alerts"][0] for b in bodies]
    assert {a["labels"]["alertname"] for a in alerts} == {"seizure_torque_above_model"}
    assert len({a["fingerprint"] for a in alerts}) == 1
    assert len({r.message_id for r in receiver.requests}) == 3
    deliveries = client.get(f"/v1/webhooks/{made.json()['id']}/deliveries", headers=admin).json()
    assert {d["status"] for d in deliveries} == {"delivered"}
