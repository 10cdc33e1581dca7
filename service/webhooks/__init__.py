"""Alarm webhooks: Standard Webhooks signing, payload formats, a transactional outbox and its
dispatcher (at-least-once delivery, in order per alarm, retries with back-off, dead letters).

The alarm engine calls :func:`service.webhooks.outbox.enqueue` inside the transition's own
transaction, so a message exists exactly when its transition was committed; dispatchers
(``plugwatch serve`` itself, or ``plugwatch dispatch`` workers) deliver the outbox.
"""
