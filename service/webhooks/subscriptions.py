"""Webhook subscriptions and their delivery log, as the API manages them.

A subscription's signing secret is returned once, by :func:`create_subscription`; nothing
else shows it.
"""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from core.clock import from_us, now_us
from service.errors import FieldProblem, InvalidInputError, NotFoundError
from service.schemas import (
    AttemptPublic,
    DeliveryPublic,
    Filters,
    WebhookCreate,
    WebhookCreated,
    WebhookPublic,
    WebhookUpdate,
)
from service.tables import DeliveryAttemptRow, OutboxRow, SubscriptionRow
from service.webhooks.destinations import DestinationPolicy
from service.webhooks.outbox import UNDELIVERED, replay
from service.webhooks.signing import generate_secret


def webhook_public(row: SubscriptionRow) -> WebhookPublic:
    # stored filters are shown as stored (one saved before rules were checked still shows)
    return WebhookPublic(id=row.id, url=row.url, format=row.format,
                         filters=Filters.model_construct(**(row.filters or {})),
                         enabled=row.enabled, disabled_reason=row.disabled_reason,
                         created_at=from_us(row.created_us))


def get_subscription(session: Session, webhook_id: int) -> SubscriptionRow:
    row = session.get(SubscriptionRow, webhook_id)
    if row is None:
        raise NotFoundError("webhook", webhook_id)
    return row


def _check_destination(url: str, policy: DestinationPolicy) -> None:
    try:
        policy.check_url(url)
    except ValueError as error:
        raise InvalidInputError([FieldProblem("body.url", str(error))]) from None


def create_subscription(session: Session, body: WebhookCreate,
                        policy: DestinationPolicy) -> WebhookCreated:
    """Subscribe a receiver ``policy`` admits; the result holds its signing secret (shown
    only now)."""
    _check_destination(body.url, policy)
    row = SubscriptionRow(url=body.url, secret=generate_secret(), format=body.format,
                          filters=body.filters.model_dump(), enabled=True, created_us=now_us())
    session.add(row)
    session.flush()
    return WebhookCreated(**webhook_public(row).model_dump(), secret=row.secret)


def list_subscriptions(session: Session) -> list[WebhookPublic]:
    rows = session.scalars(select(SubscriptionRow).order_by(SubscriptionRow.id))
    return [webhook_public(r) for r in rows]


def update_subscription(session: Session, webhook_id: int, body: WebhookUpdate,
                        policy: DestinationPolicy) -> WebhookPublic:
    """Change the URL, format or filters; ``enabled: true`` re-enables after a 410."""
    row = get_subscription(session, webhook_id)
    if body.url is not None:
        _check_destination(body.url, policy)
        row.url = body.url
    if body.format is not None:
        row.format = body.format
    if body.filters is not None:
        row.filters = body.filters.model_dump()
    if body.enabled is not None:
        row.enabled = body.enabled
        row.disabled_reason = None if body.enabled else "disabled by an administrator"
    session.flush()
    return webhook_public(row)


def delete_subscription(session: Session, webhook_id: int) -> None:
    """Remove the subscription with its queued messages and their log."""
    session.delete(get_subscription(session, webhook_id))


def _attempt_log(session: Session, outbox_ids: list[int]) -> dict[int, list[AttemptPublic]]:
    log: dict[int, list[AttemptPublic]] = {i: [] for i in outbox_ids}
    rows = session.scalars(select(DeliveryAttemptRow)
                           .where(DeliveryAttemptRow.outbox_id.in_(outbox_ids))
                           .order_by(DeliveryAttemptRow.id))
    for a in rows:
        log[a.outbox_id].append(AttemptPublic(attempt=a.attempt, sent_at=from_us(a.sent_us),
                                              duration_ms=a.duration_ms,
                                              status_code=a.status_code, error=a.error))
    return log


def _delivery(row: OutboxRow, log: list[AttemptPublic]) -> DeliveryPublic:
    waiting = row.status in UNDELIVERED
    return DeliveryPublic(
        id=row.id, message_id=row.message_id, ordering_key=row.ordering_key, status=row.status,
        attempts=row.attempts, next_attempt_at=from_us(row.next_attempt_us) if waiting else None,
        created_at=from_us(row.created_us),
        delivered_at=from_us(row.delivered_us) if row.delivered_us is not None else None,
        last_status=row.last_status, last_error=row.last_error, attempt_log=log)


def deliveries(session: Session, webhook_id: int, limit: int) -> list[DeliveryPublic]:
    """The subscription's messages, newest first, each with its delivery attempts."""
    get_subscription(session, webhook_id)
    rows = list(session.scalars(select(OutboxRow).where(OutboxRow.subscription_id == webhook_id)
                                .order_by(OutboxRow.id.desc()).limit(limit)))
    log = _attempt_log(session, [r.id for r in rows])
    return [_delivery(r, log[r.id]) for r in rows]


def replay_delivery(session: Session, outbox_id: int) -> DeliveryPublic:
    """Send a dead, disabled or delivered message again, with the same webhook-id."""
    replay(session.connection(), outbox_id)
    row = session.get(OutboxRow, outbox_id, populate_existing=True)
    if row is None:
        raise NotFoundError("delivery", outbox_id)
    return _delivery(row, _attempt_log(session, [row.id])[row.id])
