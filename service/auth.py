"""API keys: random, shown once, stored as a peppered hash, compared in constant time.

A key looks like ``pw_<prefix>_<secret>``; the prefix finds the row, HMAC-SHA256 of the whole key
with the server secret is what is stored. Scopes: ``read`` (control room), ``ingest``
(adapters), ``admin`` (configuration; also allowed everything ``read`` and ``ingest`` are).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from collections.abc import Iterable

from sqlalchemy import select
from sqlalchemy.orm import Session

from core.clock import now_us
from service.tables import ApiKeyRow

SCOPES = ("read", "ingest", "admin")
KEY_PREFIX = "pw_"


class KeyError_(ValueError):
    """A key request that cannot be honoured (unknown scope)."""


def hash_key(key: str, secret_key: str) -> str:
    return hmac.new(secret_key.encode(), key.encode(), hashlib.sha256).hexdigest()


def create_key(session: Session, name: str, scopes: Iterable[str], secret_key: str) -> str:
    """Store a new key and return its plaintext (the only time it is visible)."""
    wanted = sorted(set(scopes))
    unknown = [s for s in wanted if s not in SCOPES]
    if unknown or not wanted:
        raise KeyError_(f"scope: must be one or more of {', '.join(SCOPES)}, got "
                        f"{', '.join(unknown) or 'none'}")
    prefix = secrets.token_hex(6)
    key = f"{KEY_PREFIX}{prefix}_{secrets.token_urlsafe(32)}"
    session.add(ApiKeyRow(name=name, prefix=prefix, key_hash=hash_key(key, secret_key),
                          scopes=",".join(wanted), created_us=now_us()))
    return key


def verify_key(session: Session, presented: str, secret_key: str) -> ApiKeyRow | None:
    """The key's row if ``presented`` is a valid, unrevoked key; None otherwise."""
    parts = presented.split("_", 2)
    if len(parts) != 3 or f"{parts[0]}_" != KEY_PREFIX:
        return None
    row = session.scalars(select(ApiKeyRow).where(ApiKeyRow.prefix == parts[1])).first()
    expected = row.key_hash if row else hash_key("decoy", secret_key)
    ok = hmac.compare_digest(expected, hash_key(presented, secret_key))
    return row if ok and row is not None and row.revoked_us is None else None


def allows(row: ApiKeyRow, scope: str) -> bool:
    """Whether a key's scopes grant ``scope`` (admin grants every scope)."""
    granted = set(row.scopes.split(","))
    return scope in granted or "admin" in granted
