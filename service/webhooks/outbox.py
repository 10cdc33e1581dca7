"""The transactional outbox: webhook messages written in the alarm transition's transaction.

A message is a row per (event, subscription) with a stable ``message_id`` (the
``webhook-id`` of every attempt); ``ordering_key`` ``"{feeder_id}:{rule}"`` keeps the
transitions of one alarm in order for each subscription.
"""

from __future__ import annotations

import uuid
from typing import Any

from sqlalchemy import Connection, insert, select, update

from core.clock import now_us
from service.errors import ConflictError, NotFoundError
from service.tables import OutboxRow, SubscriptionRow
from service.webhooks.payloads import render
from service.webhooks.wakeup import queued

FILTER_FIELDS = ("feeder_ids", "rules", "priorities", "transitions")
REPLAYABLE = ("dead", "disabled", "delivered")
UNDELIVERED = ("pending", "sending")


def _facets(event: dict[str, Any]) -> dict[str, Any]:
    alarm = event["alarm"]
    return {"feeder_ids": event["feeder"]["id"], "rules": alarm["rule"],
            "priorities": alarm["priority"], "transitions": event["transition"]}


def matches(filters: dict[str, Any] | None, event: dict[str, Any]) -> bool:
    """Whether ``event`` passes ``filters``; a missing or empty list admits everything."""
    facets, wanted = _facets(event), filters or {}
    return all(not wanted.get(name) or facets[name] in wanted[name] for name in FILTER_FIELDS)


def ordering_key(event: dict[str, Any]) -> str:
    return f"{event['feeder']['id']}:{event['alarm']['rule']}"


def receiver_name(subscription_id: int) -> str:
    return f"plugwatch-webhook-{subscription_id}"


def enqueue(conn: Connection, event: dict[str, Any], external_url: str = "") -> int:
    """Queue ``event`` for every enabled subscription it matches; the rows inserted.

    Call inside the transition's transaction, after the alarm's row is written (so that
    transitions of one alarm get increasing outbox ids in commit order).
    """
    now = now_us()
    query = select(SubscriptionRow.id, SubscriptionRow.format, SubscriptionRow.filters)
    rows = [
        {"subscription_id": sub.id, "message_id": "msg_" + uuid.uuid4().hex,
         "ordering_key": ordering_key(event), "status": "pending", "attempts": 0,
         "body": render(event, sub.format, receiver_name(sub.id), external_url),
         "next_attempt_us": now, "created_us": now}
        for sub in conn.execute(query.where(SubscriptionRow.enabled.is_(True))
                                .order_by(SubscriptionRow.id))
        if matches(sub.filters, event)
    ]
    if rows:
        conn.execute(insert(OutboxRow), rows)
        queued(conn)
    return len(rows)


def replay(conn: Connection, outbox_id: int) -> None:
    """Send a dead, disabled or delivered message again: pending, attempts reset, same id."""
    row = conn.execute(select(OutboxRow.status, SubscriptionRow.enabled)
                       .join(SubscriptionRow, SubscriptionRow.id == OutboxRow.subscription_id)
                       .where(OutboxRow.id == outbox_id)).first()
    if row is None:
        raise NotFoundError("delivery", outbox_id)
    if row.status not in REPLAYABLE:
        raise ConflictError(f"delivery {outbox_id} is {row.status}; only "
                            f"{', '.join(REPLAYABLE)} messages can be replayed")
    if not row.enabled:
        raise ConflictError("the subscription is disabled; re-enable it (PATCH enabled=true) "
                            "before replaying its messages")
    conn.execute(update(OutboxRow).where(OutboxRow.id == outbox_id).values(
        status="pending", attempts=0, next_attempt_us=now_us(), delivered_us=None))
    queued(conn)
