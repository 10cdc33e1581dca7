"""The /v1/webhooks routes: subscriptions, their delivery log, and replay of a message.

Each handler translates HTTP to one call of :mod:`service.webhooks.subscriptions`.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from service.api.deps import AdminScope, SessionDep, State
from service.api.docs import message
from service.api.params import PathId
from service.schemas import (
    DeliveryPublic,
    WebhookCreate,
    WebhookCreated,
    WebhookPublic,
    WebhookUpdate,
)
from service.webhooks import subscriptions

router = APIRouter(prefix="/v1", tags=["webhooks"])

CONFLICT = message(409, "The message or its subscription is in a state that forbids a replay")


@router.post("/webhooks", status_code=201, dependencies=[AdminScope])
def webhooks_create(body: WebhookCreate, session: SessionDep, state: State) -> WebhookCreated:
    """Subscribe a receiver to alarm transitions; the response holds its signing secret.
    Receivers on loopback, private, link-local or other non-public addresses are refused
    unless PLUGWATCH_WEBHOOK_ALLOW_PRIVATE names them (docs/security.md)."""
    created = subscriptions.create_subscription(session, body, state.settings.webhook_destinations)
    session.commit()
    return created


@router.get("/webhooks", dependencies=[AdminScope])
def webhooks_list(session: SessionDep) -> list[WebhookPublic]:
    return subscriptions.list_subscriptions(session)


@router.get("/webhooks/{webhook_id}", dependencies=[AdminScope])
def webhooks_get(webhook_id: PathId, session: SessionDep) -> WebhookPublic:
    return subscriptions.webhook_public(subscriptions.get_subscription(session, webhook_id))


@router.patch("/webhooks/{webhook_id}", dependencies=[AdminScope])
def webhooks_update(webhook_id: PathId, body: WebhookUpdate, session: SessionDep,
                    state: State) -> WebhookPublic:
    """Change the URL, format or filters; ``enabled: true`` re-enables after a 410."""
    updated = subscriptions.update_subscription(session, webhook_id, body,
                                                state.settings.webhook_destinations)
    session.commit()
    return updated


@router.delete("/webhooks/{webhook_id}", status_code=204, dependencies=[AdminScope])
def webhooks_delete(webhook_id: PathId, session: SessionDep) -> Response:
    """Remove the subscription with its queued messages and their log."""
    subscriptions.delete_subscription(session, webhook_id)
    session.commit()
    return Response(status_code=204)


@router.get("/webhooks/{webhook_id}/deliveries", dependencies=[AdminScope])
def webhooks_deliveries(
    webhook_id: PathId, session: SessionDep,
    limit: Annotated[int, Query(ge=1, le=1000, description="Most messages, newest first")] = 100,
) -> list[DeliveryPublic]:
    """The subscription's messages, newest first, each with its delivery attempts (admin only:
    it holds the start of each receiver's answers)."""
    return subscriptions.deliveries(session, webhook_id, limit)


@router.post("/webhooks/deliveries/{outbox_id}/replay", dependencies=[AdminScope],
             responses=CONFLICT)
def webhooks_replay(outbox_id: PathId, session: SessionDep) -> DeliveryPublic:
    """Send a dead, disabled or delivered message again, with the same webhook-id."""
    replayed = subscriptions.replay_delivery(session, outbox_id)
    session.commit()
    return replayed
