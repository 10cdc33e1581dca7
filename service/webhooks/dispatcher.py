"""The outbox dispatcher: delivers webhook messages at least once, in order per alarm.

Each round claims due rows in a short transaction (PostgreSQL: ``FOR UPDATE SKIP LOCKED``, so
several dispatchers share one outbox; SQLite: one ``BEGIN IMMEDIATE`` writer at a time) and
marks them ``sending`` with a lease: ``next_attempt_us`` becomes the lease's end, so a row
whose dispatcher died is claimed again once the lease expires, with the same webhook-id. Only
the oldest undelivered row of each (subscription, ordering key) queue is eligible, so one
alarm's transitions arrive in order while other queues go on regardless.

Statuses: ``pending`` → ``sending`` → ``delivered`` | ``pending`` (retry later) | ``dead``
(schedule exhausted) | ``disabled`` (the receiver answered 410 Gone).
"""

from __future__ import annotations

import email.utils
import logging
import random
import ssl
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC

import httpx
from sqlalchemy import Connection, Engine, Select, insert, select, update
from sqlalchemy.orm import aliased

from core.clock import from_us, now_us
from service.tables import DeliveryAttemptRow, OutboxRow, SubscriptionRow
from service.webhooks import signing
from service.webhooks.destinations import DestinationPolicy, DestinationRefused, GuardedTransport
from service.webhooks.outbox import UNDELIVERED
from service.webhooks.wakeup import Wakeup

log = logging.getLogger(__name__)

USER_AGENT = "PlugWatch-Webhooks/1"
ERROR_PAUSE_S = 5.0
"""Pause after a round failed (database unreachable), so the log is not flooded"""


@dataclass(frozen=True, slots=True)
class DispatchConfig:
    timeout_s: float = 15.0
    """Request timeout (connect, read, write each) [s]; the spec recommends 15-30 s"""
    schedule_s: tuple[float, ...] = (1, 5, 30, 120, 600, 1800, 3600)
    """Delay before each retry [s]; a message fails ``len(schedule_s) + 1`` times, then dies"""
    jitter_fraction: float = 0.2
    """Each delay is scaled by a uniform factor in 1 ± this [-]"""
    lease_s: float = 60.0
    """How long a claimed message belongs to its dispatcher [s]; keep it above timeout_s"""
    batch: int = 50
    """Most messages claimed (and sent concurrently) per round"""
    poll_interval_s: float = 0.2
    """Longest pause after a round that found nothing due [s]: a commit that queues a message
    wakes the dispatcher sooner (service/webhooks/wakeup.py); the poll finds retries that
    fell due and whatever no wake-up announced"""
    max_retry_after_s: float = 86_400.0
    """Longest wait a receiver's Retry-After can impose [s]"""
    wake_on_commit: bool = True
    """Wake when a commit queues a message; False: poll only (the benchmarks' baseline)"""
    destinations: DestinationPolicy = field(default_factory=DestinationPolicy)
    """Non-public receivers allowed (default: none; PLUGWATCH_WEBHOOK_ALLOW_PRIVATE)"""


@dataclass(frozen=True, slots=True)
class Claim:
    """A message claimed for one attempt; ``lease_us`` is the claim's token."""

    id: int
    subscription_id: int
    message_id: str
    body: str
    attempt: int
    lease_us: int
    url: str
    secret: str


@dataclass(frozen=True, slots=True)
class Outcome:
    """What one attempt got: a status code, or an error without one."""

    sent_us: int
    duration_ms: float
    status_code: int | None
    error: str | None
    retry_after_s: float | None = None

    @property
    def delivered(self) -> bool:
        return self.status_code is not None and 200 <= self.status_code < 300


def retry_after_s(value: str | None, now_s: float) -> float | None:
    """A ``Retry-After`` header as seconds from ``now_s``: delta-seconds or an HTTP-date."""
    text = (value or "").strip()
    if text.isdigit():
        return float(text)
    try:
        moment = email.utils.parsedate_to_datetime(text)
    except (TypeError, ValueError):
        return None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return max(0.0, moment.timestamp() - now_s)


def retry_delay_s(attempts: int, config: DispatchConfig, retry_after: float | None,
                  rng: random.Random) -> float | None:
    """The wait after ``attempts`` failed attempts, or None once the schedule is exhausted."""
    if attempts > len(config.schedule_s):
        return None
    jitter = rng.uniform(-config.jitter_fraction, config.jitter_fraction)
    delay = config.schedule_s[attempts - 1] * (1.0 + jitter)
    if retry_after is not None and retry_after > delay:
        delay = min(retry_after, config.max_retry_after_s)
    return delay


@contextmanager
def write_transaction(engine: Engine) -> Iterator[Connection]:
    """A transaction that may write; on SQLite it takes the write lock first, because a
    read-then-write transaction in WAL mode fails rather than waits for another writer."""
    with engine.connect() as conn:
        if conn.dialect.name == "sqlite":
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        yield conn
        conn.commit()


class Dispatcher:
    """Delivers the outbox of ``engine``; several may run at once (threads or processes)."""

    def __init__(self, engine: Engine, config: DispatchConfig | None = None) -> None:
        self.engine, self.config = engine, config or DispatchConfig()
        self._client = httpx.Client(timeout=self.config.timeout_s, follow_redirects=False,
                                    transport=GuardedTransport(self.config.destinations))
        self._pool = ThreadPoolExecutor(self.config.batch, thread_name_prefix="webhook")
        self._rng = random.Random()

    def close(self) -> None:
        self._pool.shutdown(wait=True)
        self._client.close()

    def __enter__(self) -> Dispatcher:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def run_once(self) -> int:
        """Claim the due messages and attempt each once, concurrently; how many."""
        claims = self.claim(self.config.batch)
        for _ in self._pool.map(self.deliver, claims):
            pass
        return len(claims)

    def run_forever(self, stop: threading.Event,
                    started: Callable[[Wakeup], object] | None = None) -> None:
        """Dispatch until ``stop`` is set, keeping up to ``batch`` attempts in flight, so a
        slow receiver holds up only its own messages; a failing round is logged and retried.
        Between rounds it sleeps until a commit queues a message, an attempt ends, or the
        poll interval passes; ``started`` gets the wake-up once it exists."""
        in_flight: set[Future[Outcome]] = set()
        wakeup = Wakeup(self.engine, listen=self.config.wake_on_commit)
        if started is not None:
            started(wakeup)
        try:
            while not stop.is_set():
                in_flight = _settled(in_flight)
                try:
                    claims = self.claim(self.config.batch - len(in_flight))
                except Exception:
                    log.exception("claiming webhook messages failed; retrying in %.0f s",
                                  ERROR_PAUSE_S)
                    stop.wait(ERROR_PAUSE_S)
                    continue
                for claim in claims:
                    future = self._pool.submit(self.deliver, claim)
                    future.add_done_callback(lambda _f: wakeup.event.set())
                    in_flight.add(future)
                if not claims:
                    wakeup.wait(self.config.poll_interval_s, stop)
            wait(in_flight)
            _settled(in_flight)
        finally:
            wakeup.close()

    def claim(self, limit: int) -> list[Claim]:
        """Lease up to ``limit`` due queue heads to this dispatcher, in one short transaction."""
        if limit <= 0:
            return []
        now = now_us()
        lease_us = now + round(self.config.lease_s * 1e6)
        with write_transaction(self.engine) as conn:
            ids = list(conn.execute(self._due(conn, now, limit)).scalars())
            if not ids:
                return []
            conn.execute(update(OutboxRow).where(OutboxRow.id.in_(ids)).values(
                status="sending", attempts=OutboxRow.attempts + 1, next_attempt_us=lease_us))
            rows = conn.execute(
                select(OutboxRow.id, OutboxRow.subscription_id, OutboxRow.message_id,
                       OutboxRow.body, OutboxRow.attempts, SubscriptionRow.url,
                       SubscriptionRow.secret)
                .join(SubscriptionRow, SubscriptionRow.id == OutboxRow.subscription_id)
                .where(OutboxRow.id.in_(ids)).order_by(OutboxRow.id))
            return [Claim(r.id, r.subscription_id, r.message_id, r.body, r.attempts, lease_us,
                          r.url, r.secret) for r in rows]

    @staticmethod
    def _due(conn: Connection, now: int, limit: int) -> Select[int]:
        earlier = aliased(OutboxRow, name="earlier")
        blocked = select(earlier.id).where(
            earlier.subscription_id == OutboxRow.subscription_id,
            earlier.ordering_key == OutboxRow.ordering_key,
            earlier.id < OutboxRow.id, earlier.status.in_(UNDELIVERED)).exists()
        query = (select(OutboxRow.id)
                 .join(SubscriptionRow, SubscriptionRow.id == OutboxRow.subscription_id)
                 .where(OutboxRow.status.in_(UNDELIVERED), OutboxRow.next_attempt_us <= now,
                        SubscriptionRow.enabled.is_(True), ~blocked)
                 .order_by(OutboxRow.id).limit(limit))
        if conn.dialect.name == "postgresql":
            query = query.with_for_update(skip_locked=True, of=OutboxRow)
        return query

    def deliver(self, claim: Claim) -> Outcome:
        """Attempt ``claim`` once and record the outcome."""
        outcome = self.send(claim)
        with write_transaction(self.engine) as conn:
            record(conn, claim, outcome, self.config, self._rng)
        return outcome

    def send(self, claim: Claim) -> Outcome:
        """POST the message, signed for this attempt's timestamp."""
        body = claim.body.encode()
        sent_us = now_us()
        headers = {**signing.headers(claim.secret, claim.message_id, sent_us // 1_000_000, body),
                   "content-type": "application/json", "user-agent": USER_AGENT}
        started_s = time.perf_counter()
        try:
            response = self._client.post(claim.url, content=body, headers=headers)
        except httpx.TimeoutException as error:
            return Outcome(sent_us, _elapsed_ms(started_s), None,
                           f"timeout after {self.config.timeout_s:g} s ({type(error).__name__})")
        except Exception as error:  # any failure to talk to the receiver is a failed attempt
            log.info("webhook message %s: %s: %s", claim.message_id, type(error).__name__, error)
            return Outcome(sent_us, _elapsed_ms(started_s), None, failure(error))
        return _response_outcome(response, sent_us, _elapsed_ms(started_s))


def failure(error: Exception) -> str:
    """What the delivery log says of a failed connection: the kind of failure, never the
    error's own text (addresses, ports and a service's greeting would map the inside)."""
    chain = _chain(error)
    refused = next((e for e in chain if isinstance(e, DestinationRefused)), None)
    if refused is not None:
        return f"destination refused: {refused}"
    if isinstance(error, httpx.ConnectError):
        if any(isinstance(e, ssl.SSLError) for e in chain):
            return "TLS handshake failed (certificate or protocol)"
        return "connection failed (refused, unreachable or reset)"
    if isinstance(error, httpx.RemoteProtocolError):
        return "the receiver broke the HTTP protocol or closed the connection"
    if isinstance(error, httpx.TransportError):
        return "connection lost during the request"
    return f"request failed ({type(error).__name__})"


def _chain(error: BaseException) -> list[BaseException]:
    out: list[BaseException] = []
    cause: BaseException | None = error
    while cause is not None and len(out) < 10:
        out.append(cause)
        cause = cause.__cause__ or cause.__context__
    return out


def _settled(futures: set[Future[Outcome]]) -> set[Future[Outcome]]:
    """The futures still running; logs those that ended in an exception."""
    done = {f for f in futures if f.done()}
    for future in done:
        if future.exception() is not None:
            log.error("webhook delivery failed; its lease will expire and it is retried",
                      exc_info=future.exception())
    return futures - done


def _elapsed_ms(started_s: float) -> float:
    return (time.perf_counter() - started_s) * 1e3


def _response_outcome(response: httpx.Response, sent_us: int, duration_ms: float) -> Outcome:
    code = response.status_code
    if 200 <= code < 300:
        return Outcome(sent_us, duration_ms, code, None)
    if 300 <= code < 400:
        error = (f"redirect to {response.headers.get('location', '?')!r} not followed; "
                 "point the subscription at the final URL")
    else:
        error = f"HTTP {code}: {response.text[:200]}".rstrip(": ")
    asked_s = retry_after_s(response.headers.get("retry-after"), sent_us / 1e6)
    return Outcome(sent_us, duration_ms, code, error, asked_s)


def record(conn: Connection, claim: Claim, outcome: Outcome, config: DispatchConfig,
           rng: random.Random) -> None:
    """Log the attempt and move the message on, unless its lease was lost meanwhile."""
    if outcome.status_code == 410:
        # a 410 rewrites every undelivered row of the subscription: take the subscription's
        # lock before any outbox row's, so two 410s in flight cannot deadlock
        conn.execute(select(SubscriptionRow.id).where(
            SubscriptionRow.id == claim.subscription_id).with_for_update())
    locked = select(OutboxRow.id).where(OutboxRow.id == claim.id).with_for_update()
    if conn.execute(locked).first() is None:
        log.info("webhook message %s was deleted with its subscription during its attempt",
                 claim.message_id)
        return
    conn.execute(insert(DeliveryAttemptRow).values(
        outbox_id=claim.id, attempt=claim.attempt, sent_us=outcome.sent_us,
        duration_ms=outcome.duration_ms, status_code=outcome.status_code, error=outcome.error))
    if outcome.status_code == 410:
        _disable(conn, claim, outcome)
        return
    values = {"last_status": outcome.status_code, "last_error": outcome.error,
              **_next_state(claim, outcome, config, rng)}
    changed = conn.execute(update(OutboxRow).where(
        OutboxRow.id == claim.id, OutboxRow.status == "sending",
        OutboxRow.next_attempt_us == claim.lease_us).values(**values)).rowcount
    if not changed:
        log.warning("webhook message %s: lease lost before its attempt %d was recorded",
                    claim.message_id, claim.attempt)
    else:
        log.info("webhook message %s attempt %d: %s -> %s", claim.message_id, claim.attempt,
                 outcome.status_code or outcome.error, values["status"])


def _next_state(claim: Claim, outcome: Outcome, config: DispatchConfig,
                rng: random.Random) -> dict[str, object]:
    if outcome.delivered:
        return {"status": "delivered", "delivered_us": now_us()}
    delay = retry_delay_s(claim.attempt, config, outcome.retry_after_s, rng)
    if delay is None:
        return {"status": "dead"}
    return {"status": "pending", "next_attempt_us": now_us() + round(delay * 1e6)}


def _disable(conn: Connection, claim: Claim, outcome: Outcome) -> None:
    # 410 Gone: the receiver wants no more messages (spec: disable the endpoint).
    reason = (f"the receiver answered 410 Gone to message {claim.message_id} at "
              f"{from_us(outcome.sent_us).isoformat()}")
    conn.execute(update(SubscriptionRow).where(SubscriptionRow.id == claim.subscription_id)
                 .values(enabled=False, disabled_reason=reason))
    conn.execute(update(OutboxRow).where(OutboxRow.subscription_id == claim.subscription_id,
                                       OutboxRow.status.in_(UNDELIVERED))
                 .values(status="disabled"))
    conn.execute(update(OutboxRow).where(OutboxRow.id == claim.id)
                 .values(last_status=outcome.status_code, last_error=outcome.error))
    log.warning("webhook subscription %d disabled: %s", claim.subscription_id, reason)
