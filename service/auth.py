"""API keys: random, shown once, stored as a peppered hash, compared in constant time, with a
lifecycle (expiry, last use, revocation that takes effect on the next request).

A key looks like ``pw_<prefix>_<secret>``; the prefix finds the row, HMAC-SHA256 of the whole key
with the server secret is what is stored. The key gate keeps the keys it verified in a
:class:`service.read_cache.ReadCache`: a key revoked by this process stops working on the next
request, one revoked by another process sharing the database within ``PLUGWATCH_CACHE_TTL_S``
(1 s), and an expired one at its expiry, cached or not.

Scopes (docs/security.md): ``read`` (dashboards, reports), ``operate`` (the control room: read,
and acknowledge, comment, shelve and unshelve alarms), ``ingest`` (adapters), ``admin``
(configuration, keys, webhooks; everything the others may do).
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from typing import get_args

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from core.clock import from_us, now_us, to_us
from core.errors import PlugWatchError
from core.limits import MAX_ID
from service.errors import FieldProblem, InvalidInputError, NotFoundError
from service.schemas import KeyCreate, KeyCreated, KeyPublic, Scope
from service.tables import ApiKeyRow

SCOPES: tuple[str, ...] = get_args(Scope)
IMPLIED: dict[str, frozenset[str]] = {
    "read": frozenset({"read"}),
    "operate": frozenset({"operate", "read"}),
    "ingest": frozenset({"ingest"}),
    "admin": frozenset(SCOPES),
}
"""What each scope grants"""
KEY_PREFIX = "pw_"
_KEY_FORM = re.compile(r"^pw_([0-9a-f]{12})_[A-Za-z0-9_-]{16,128}$")
LAST_USED_RESOLUTION_US = 60_000_000
"""``last_used`` is written at most once a minute per key: a write per request would serialise
every read behind SQLite's one writer"""


class KeyError_(PlugWatchError, ValueError):
    """A key request that cannot be honoured (unknown scope)."""


@dataclass(frozen=True, slots=True)
class ApiKey:
    """A key that authenticated a request."""

    id: int
    prefix: str
    name: str
    scopes: frozenset[str]
    expires_us: int | None = None
    """When it expires [µs]; None: never"""

    @property
    def actor(self) -> str:
        """How the journal names the key: ``key:<name>#<id>``"""
        return f"key:{self.name}#{self.id}"

    def grants(self, scope: str) -> bool:
        return any(scope in IMPLIED[s] for s in self.scopes if s in IMPLIED)


class Unauthenticated(Exception):
    """No usable key; the message says why (shown to the caller with the 401)."""


def hash_key(key: str, secret_key: str) -> str:
    return hmac.new(secret_key.encode(), key.encode(), hashlib.sha256).hexdigest()


def issue_key(session: Session, name: str, scopes: Iterable[str], secret_key: str,
              expires_us: int | None = None) -> tuple[ApiKeyRow, str]:
    """Store a new key; return its row and its plaintext (the only time it is visible)."""
    wanted = sorted(set(scopes))
    unknown = [s for s in wanted if s not in SCOPES]
    if unknown or not wanted:
        raise KeyError_(f"scope: must be one or more of {', '.join(SCOPES)}, got "
                        f"{', '.join(unknown) or 'none'}")
    if expires_us is not None and expires_us <= now_us():
        raise KeyError_("expires: must be in the future")
    prefix = secrets.token_hex(6)
    key = f"{KEY_PREFIX}{prefix}_{secrets.token_urlsafe(32)}"
    row = ApiKeyRow(name=name, prefix=prefix, key_hash=hash_key(key, secret_key),
                    scopes=",".join(wanted), created_us=now_us(), expires_us=expires_us)
    session.add(row)
    session.flush()
    return row, key


def create_key(session: Session, name: str, scopes: Iterable[str], secret_key: str,
               expires_us: int | None = None) -> str:
    """Store a new key and return its plaintext (the only time it is visible)."""
    return issue_key(session, name, scopes, secret_key, expires_us)[1]


def authenticate(session: Session, presented: str, secret_key: str) -> ApiKey:
    """The key ``presented`` stands for; raise :class:`Unauthenticated` saying why not.

    Only a caller holding the whole key learns that it was revoked or has expired."""
    match = _KEY_FORM.match(presented)
    row = (session.scalars(select(ApiKeyRow).where(ApiKeyRow.prefix == match.group(1))).first()
           if match else None)
    expected = row.key_hash if row else hash_key("decoy", secret_key)
    if not hmac.compare_digest(expected, hash_key(presented, secret_key)) or row is None:
        raise Unauthenticated("invalid API key")
    now = now_us()
    if row.revoked_us is not None:
        raise Unauthenticated(f"this API key was revoked at {from_us(row.revoked_us).isoformat()}")
    if row.expires_us is not None and row.expires_us <= now:
        raise Unauthenticated(f"this API key expired at {from_us(row.expires_us).isoformat()}")
    if row.last_used_us is None or now - row.last_used_us >= LAST_USED_RESOLUTION_US:
        session.execute(update(ApiKeyRow).where(ApiKeyRow.id == row.id)
                        .values(last_used_us=now))
        session.commit()
    return ApiKey(row.id, row.prefix, row.name, frozenset(row.scopes.split(",")),
                  row.expires_us)


# ------------------------------------------------------------------------ the lifecycle


def key_public(row: ApiKeyRow) -> KeyPublic:
    now = now_us()
    return KeyPublic(
        id=row.id, prefix=row.prefix, name=row.name, scopes=row.scopes.split(","),
        created_at=from_us(row.created_us),
        last_used_at=from_us(row.last_used_us) if row.last_used_us is not None else None,
        expires_at=from_us(row.expires_us) if row.expires_us is not None else None,
        revoked_at=from_us(row.revoked_us) if row.revoked_us is not None else None,
        active=row.revoked_us is None and (row.expires_us is None or row.expires_us > now))


def list_keys(session: Session) -> list[KeyPublic]:
    """Every key, revoked and expired ones too, oldest first (never a secret)."""
    return [key_public(r) for r in session.scalars(select(ApiKeyRow).order_by(ApiKeyRow.id))]


def get_key(session: Session, key_id: int) -> ApiKeyRow:
    row = session.get(ApiKeyRow, key_id)
    if row is None:
        raise NotFoundError("API key", key_id)
    return row


def find_key(session: Session, prefix: str) -> ApiKeyRow:
    """The key whose prefix (``pw_<prefix>_...``) or id is ``prefix``."""
    wanted = prefix.removeprefix(KEY_PREFIX).split("_", 1)[0]
    row = session.scalars(select(ApiKeyRow).where(ApiKeyRow.prefix == wanted)).first()
    if row is None and wanted.isdigit() and int(wanted) <= MAX_ID:
        row = session.get(ApiKeyRow, int(wanted))
    if row is None:
        raise NotFoundError("API key", prefix)
    return row


def create_key_public(session: Session, body: KeyCreate, secret_key: str) -> KeyCreated:
    """A new key from the admin API; the answer holds its secret (shown only now)."""
    expires_us = None
    if body.expires_at is not None:
        expires_us = to_us(body.expires_at)
        if expires_us <= now_us():
            raise InvalidInputError([FieldProblem("body.expires_at", "must be in the future")])
    row, key = issue_key(session, body.name, body.scopes, secret_key, expires_us)
    return KeyCreated(**key_public(row).model_dump(), key=key)


def revoke_key(session: Session, key_id: int) -> KeyPublic:
    """Revoke the key with id ``key_id`` (the admin API)."""
    return revoke(session, get_key(session, key_id))


def revoke(session: Session, row: ApiKeyRow) -> KeyPublic:
    """Revoke ``row`` (again: no change); the next request with it gets 401."""
    if row.revoked_us is None:
        row.revoked_us = now_us()
        session.flush()
    return key_public(row)
