"""The /v1/webhooks routes: subscriptions, their delivery log, and replay of a message.

A subscription's signing secret is returned once, by the create call; nothing else shows it.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal
from urllib.parse import urlsplit

from fastapi import APIRouter, Query, Response
from pydantic import BaseModel, ConfigDict, Field, field_validator
from sqlalchemy import select
from sqlalchemy.orm import Session

from core.clock import from_us, now_us
from service.api.deps import AdminScope, ReadScope, SessionDep
from service.errors import NotFoundError
from service.tables import DeliveryAttemptRow, OutboxRow, SubscriptionRow
from service.webhooks.outbox import replay
from service.webhooks.signing import generate_secret

router = APIRouter(prefix="/v1")

Format = Literal["plugwatch", "alertmanager"]
Priority = Literal["critical", "high", "medium", "low"]
Transition = Literal["activated", "returned_to_normal", "acknowledged", "cleared", "re_alarm",
                     "shelved", "unshelved", "suppressed", "unsuppressed", "out_of_service",
                     "in_service"]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Filters(_In):
    """Which transitions to send; an empty list admits every value."""

    feeder_ids: list[int] = Field(default_factory=list)
    rules: list[str] = Field(default_factory=list)
    priorities: list[Priority] = Field(default_factory=list)
    transitions: list[Transition] = Field(default_factory=list)


def _http_url(url: str) -> str:
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError("must be an absolute http:// or https:// URL")
    return url


class WebhookCreate(_In):
    url: str = Field(max_length=2000, description="Receiver, http(s)")
    format: Format = Field("plugwatch", description="plugwatch (the event) or alertmanager (v4)")
    filters: Filters = Field(default_factory=Filters)

    @field_validator("url")
    @classmethod
    def _check_url(cls, url: str) -> str:
        return _http_url(url)


class WebhookUpdate(_In):
    url: str | None = Field(None, max_length=2000)
    format: Format | None = None
    filters: Filters | None = None
    enabled: bool | None = Field(None, description="true re-enables a disabled subscription")

    @field_validator("url")
    @classmethod
    def _check_url(cls, url: str | None) -> str | None:
        return None if url is None else _http_url(url)


class WebhookPublic(BaseModel):
    id: int
    url: str
    format: str
    filters: Filters
    enabled: bool
    disabled_reason: str | None
    created_at: datetime


class WebhookCreated(WebhookPublic):
    secret: str = Field(description="Standard Webhooks signing secret; shown only now")


class AttemptPublic(BaseModel):
    attempt: int
    sent_at: datetime
    duration_ms: float
    status_code: int | None
    error: str | None


class DeliveryPublic(BaseModel):
    id: int
    message_id: str = Field(description="The webhook-id header of every attempt")
    ordering_key: str
    status: str = Field(description="pending, sending, delivered, dead or disabled")
    attempts: int
    next_attempt_at: datetime | None
    created_at: datetime
    delivered_at: datetime | None
    last_status: int | None
    last_error: str | None
    attempt_log: list[AttemptPublic]


def _public(row: SubscriptionRow) -> WebhookPublic:
    return WebhookPublic(id=row.id, url=row.url, format=row.format,
                         filters=Filters.model_validate(row.filters or {}), enabled=row.enabled,
                         disabled_reason=row.disabled_reason, created_at=from_us(row.created_us))


def _subscription(session: Session, webhook_id: int) -> SubscriptionRow:
    row = session.get(SubscriptionRow, webhook_id)
    if row is None:
        raise NotFoundError("webhook", webhook_id)
    return row


@router.post("/webhooks", status_code=201, dependencies=[AdminScope], tags=["webhooks"])
def webhooks_create(body: WebhookCreate, session: SessionDep) -> WebhookCreated:
    """Subscribe a receiver to alarm transitions; the response holds its signing secret."""
    row = SubscriptionRow(url=body.url, secret=generate_secret(), format=body.format,
                          filters=body.filters.model_dump(), enabled=True, created_us=now_us())
    session.add(row)
    session.commit()
    return WebhookCreated(**_public(row).model_dump(), secret=row.secret)


@router.get("/webhooks", dependencies=[AdminScope], tags=["webhooks"])
def webhooks_list(session: SessionDep) -> list[WebhookPublic]:
    rows = session.scalars(select(SubscriptionRow).order_by(SubscriptionRow.id))
    return [_public(r) for r in rows]


@router.get("/webhooks/{webhook_id}", dependencies=[AdminScope], tags=["webhooks"])
def webhooks_get(webhook_id: int, session: SessionDep) -> WebhookPublic:
    return _public(_subscription(session, webhook_id))


@router.patch("/webhooks/{webhook_id}", dependencies=[AdminScope], tags=["webhooks"])
def webhooks_update(webhook_id: int, body: WebhookUpdate, session: SessionDep) -> WebhookPublic:
    """Change the URL, format or filters; ``enabled: true`` re-enables after a 410."""
    row = _subscription(session, webhook_id)
    if body.url is not None:
        row.url = body.url
    if body.format is not None:
        row.format = body.format
    if body.filters is not None:
        row.filters = body.filters.model_dump()
    if body.enabled is not None:
        row.enabled = body.enabled
        row.disabled_reason = None if body.enabled else "disabled by an administrator"
    session.commit()
    return _public(row)


@router.delete("/webhooks/{webhook_id}", status_code=204, dependencies=[AdminScope],
               tags=["webhooks"])
def webhooks_delete(webhook_id: int, session: SessionDep) -> Response:
    """Remove the subscription with its queued messages and their log."""
    session.delete(_subscription(session, webhook_id))
    session.commit()
    return Response(status_code=204)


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
    waiting = row.status in ("pending", "sending")
    return DeliveryPublic(
        id=row.id, message_id=row.message_id, ordering_key=row.ordering_key, status=row.status,
        attempts=row.attempts, next_attempt_at=from_us(row.next_attempt_us) if waiting else None,
        created_at=from_us(row.created_us),
        delivered_at=from_us(row.delivered_us) if row.delivered_us is not None else None,
        last_status=row.last_status, last_error=row.last_error, attempt_log=log)


@router.get("/webhooks/{webhook_id}/deliveries", dependencies=[ReadScope], tags=["webhooks"])
def webhooks_deliveries(
    webhook_id: int, session: SessionDep,
    limit: Annotated[int, Query(ge=1, le=1000, description="Most messages, newest first")] = 100,
) -> list[DeliveryPublic]:
    """The subscription's messages, newest first, each with its delivery attempts."""
    _subscription(session, webhook_id)
    rows = list(session.scalars(select(OutboxRow).where(OutboxRow.subscription_id == webhook_id)
                                .order_by(OutboxRow.id.desc()).limit(limit)))
    log = _attempt_log(session, [r.id for r in rows])
    return [_delivery(r, log[r.id]) for r in rows]


@router.post("/webhooks/deliveries/{outbox_id}/replay", dependencies=[AdminScope],
             tags=["webhooks"])
def webhooks_replay(outbox_id: int, session: SessionDep) -> DeliveryPublic:
    """Send a dead, disabled or delivered message again, with the same webhook-id."""
    replay(session.connection(), outbox_id)
    session.commit()
    row = session.get(OutboxRow, outbox_id, populate_existing=True)
    assert row is not None  # replay() raised NotFoundError otherwise
    return _delivery(row, _attempt_log(session, [row.id])[row.id])
