"""Standard Webhooks signatures (https://www.standardwebhooks.com, spec version 1.0.0).

The signed content is ``{webhook-id}.{webhook-timestamp}.{body}``; the signature is
``v1,`` + base64(HMAC-SHA256(secret, content)) and the secret is ``whsec_`` + base64(key).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import secrets
import time
from collections.abc import Mapping

PREFIX = "whsec_"
KEY_BYTES = 32
TOLERANCE_S = 300.0
"""How far a receiver accepts ``webhook-timestamp`` from its clock (the spec's 5 minutes)"""


class SignatureError(ValueError):
    """A webhook whose headers or signature do not verify."""


def generate_secret() -> str:
    """A fresh signing secret: ``whsec_`` + base64 of 32 random bytes."""
    return PREFIX + base64.b64encode(secrets.token_bytes(KEY_BYTES)).decode("ascii")


def _key(secret: str) -> bytes:
    encoded = secret.removeprefix(PREFIX)
    try:
        key = base64.b64decode(encoded + "=" * (-len(encoded) % 4), validate=True)
    except binascii.Error as error:
        raise ValueError("the webhook secret is not base64 after 'whsec_'") from error
    if not key:
        raise ValueError("the webhook secret is empty")
    return key


def sign(secret: str, msg_id: str, timestamp_s: int, body: bytes) -> str:
    """The ``webhook-signature`` value for one attempt."""
    content = f"{msg_id}.{timestamp_s}.".encode() + body
    digest = hmac.new(_key(secret), content, hashlib.sha256).digest()
    return "v1," + base64.b64encode(digest).decode("ascii")


def headers(secret: str, msg_id: str, timestamp_s: int, body: bytes) -> dict[str, str]:
    """The three Standard Webhooks headers of one attempt."""
    return {"webhook-id": msg_id, "webhook-timestamp": str(timestamp_s),
            "webhook-signature": sign(secret, msg_id, timestamp_s, body)}


def verify(secret: str, received: Mapping[str, str], body: bytes, *,
           tolerance_s: float = TOLERANCE_S, now_s: float | None = None) -> None:
    """Check a received webhook's headers and body; raise :class:`SignatureError` if bad.

    Accepts any one matching ``v1`` signature of the space-separated list (secret rotation).
    """
    lowered = {k.lower(): v for k, v in received.items()}
    msg_id = lowered.get("webhook-id")
    stamp = lowered.get("webhook-timestamp", "")
    signatures = lowered.get("webhook-signature", "")
    if not msg_id or not stamp.isdigit() or not signatures:
        raise SignatureError("missing or malformed webhook-id, -timestamp or -signature")
    now = time.time() if now_s is None else now_s
    if abs(now - int(stamp)) > tolerance_s:
        raise SignatureError("webhook-timestamp is outside the tolerance")
    expected = sign(secret, msg_id, int(stamp), body).encode()
    if not any(hmac.compare_digest(expected, candidate.encode())
               for candidate in signatures.split(" ")):
        raise SignatureError("no matching signature")
