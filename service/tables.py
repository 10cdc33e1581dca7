"""ORM tables (SQLAlchemy 2, typed). Tables come to exist only through Alembic (migrations/).

Readings are narrow rows keyed (feeder_id, channel, ts_us): the primary key is the index every
query needs (a feeder's channel over a time range, the latest value per channel) and makes a
re-sent reading a no-op. Time is integer microseconds since the Unix epoch, UTC, so bucketing
is integer arithmetic in the database on both engines (see docs/storage.md).
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    SmallInteger,
    String,
    Text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


class Base(DeclarativeBase):
    pass


class FeedstockRow(Base):
    __tablename__ = "feedstocks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    wall_friction_angle_deg: Mapped[float] = mapped_column(Float)
    internal_friction_angle_deg: Mapped[float] = mapped_column(Float)
    walker_case: Mapped[float] = mapped_column(Float, default=1.0)
    walker_shaft: Mapped[float] = mapped_column(Float, default=1.0)
    source: Mapped[str] = mapped_column(Text, default="")
    created_us: Mapped[int] = mapped_column(BigInteger)


class FeederRow(Base):
    __tablename__ = "feeders"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    geometry: Mapped[dict[str, Any]] = mapped_column(JSON)
    motor_rated_torque_nm: Mapped[float] = mapped_column(Float)
    gear_ratio: Mapped[float] = mapped_column(Float)
    drive_efficiency: Mapped[float] = mapped_column(Float)
    rated_screw_speed_rad_s: Mapped[float] = mapped_column(Float)
    trailing_flight: Mapped[bool] = mapped_column(Boolean, default=True)
    max_plug_pressure_pa: Mapped[float | None] = mapped_column(Float, nullable=True)
    bands: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_us: Mapped[int] = mapped_column(BigInteger)
    adapters: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)
    """Adapters ``plugwatch serve`` runs for this feeder, e.g. a CAN bus and its signals"""


class FeedstockAssignmentRow(Base):
    """Which feedstock a feeder ran from when: the history of feedstock changes."""

    __tablename__ = "feedstock_assignments"
    __table_args__ = (Index("ix_assignments_feeder_start", "feeder_id", "start_us"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    feeder_id: Mapped[int] = mapped_column(ForeignKey("feeders.id", ondelete="CASCADE"))
    feedstock_id: Mapped[int] = mapped_column(ForeignKey("feedstocks.id", ondelete="RESTRICT"))
    start_us: Mapped[int] = mapped_column(BigInteger)
    note: Mapped[str] = mapped_column(Text, default="")


class ReadingRow(Base):
    __tablename__ = "readings"
    __table_args__ = {"sqlite_with_rowid": False}  # noqa: RUF012 - SQLAlchemy's own protocol

    feeder_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    channel: Mapped[int] = mapped_column(SmallInteger, primary_key=True)
    ts_us: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    value: Mapped[float] = mapped_column(Float)
    source: Mapped[int] = mapped_column(SmallInteger)


class ApiKeyRow(Base):
    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    prefix: Mapped[str] = mapped_column(String(16), unique=True)
    key_hash: Mapped[str] = mapped_column(String(64))
    scopes: Mapped[str] = mapped_column(String(100))
    created_us: Mapped[int] = mapped_column(BigInteger)
    revoked_us: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    expires_us: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    """After this the key no longer works [µs]; None: it does not expire"""
    last_used_us: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    """When the key last authenticated a request, to the minute [µs]"""


class WebSessionRow(Base):
    """A browser session exchanged for an API key (``POST /v1/session``): it acts with the
    key's scope and ends with the key (revoked, expired) or on sign-out."""

    __tablename__ = "web_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    """HMAC-SHA256 of the cookie's opaque token with the server secret (never the token)"""
    key_id: Mapped[int] = mapped_column(ForeignKey("api_keys.id", ondelete="CASCADE"),
                                        index=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    """Sent back in ``X-CSRF-Token`` with every state-changing request made with the cookie"""
    created_us: Mapped[int] = mapped_column(BigInteger)
    expires_us: Mapped[int] = mapped_column(BigInteger)
    """After this the session no longer works [µs]"""
    revoked_us: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    """When it was signed out [µs]"""


class CalibrationRow(Base):
    """A per-feeder calibration: k = median(measured / model torque) over a healthy window."""

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    feeder_id: Mapped[int] = mapped_column(ForeignKey("feeders.id", ondelete="CASCADE"))
    k: Mapped[float] = mapped_column(Float)
    spread: Mapped[float] = mapped_column(Float)
    samples: Mapped[int] = mapped_column(Integer)
    start_us: Mapped[int] = mapped_column(BigInteger)
    end_us: Mapped[int] = mapped_column(BigInteger)
    accepted_by: Mapped[str] = mapped_column(String(200))
    created_us: Mapped[int] = mapped_column(BigInteger)
    kind: Mapped[str] = mapped_column(String(20), default="calibration")
    """``calibration`` (k from a window) or ``band`` (the learned band, one line of its history)"""
    effective_us: Mapped[int] = mapped_column(BigInteger)
    """Event time from which it holds [µs]"""
    mode: Mapped[str | None] = mapped_column(String(20), nullable=True)
    """A band's mode: provisional, learned, frozen or override"""
    lower_ratio: Mapped[float | None] = mapped_column(Float, nullable=True)
    """A band's bottom, relative to the expected torque [-]"""
    upper_ratio: Mapped[float | None] = mapped_column(Float, nullable=True)
    """A band's top, relative to the expected torque [-]"""
    q_low_ratio: Mapped[float | None] = mapped_column(Float, nullable=True)
    median_ratio: Mapped[float | None] = mapped_column(Float, nullable=True)
    q_high_ratio: Mapped[float | None] = mapped_column(Float, nullable=True)
    """The learned quantiles of measured / expected torque [-]"""
    note: Mapped[str] = mapped_column(Text, default="")


class AlarmRow(Base):
    """The current ISA-18.2 state of one rule on one feeder."""

    __tablename__ = "alarms"

    feeder_id: Mapped[int] = mapped_column(ForeignKey("feeders.id", ondelete="CASCADE"),
                                           primary_key=True)
    rule: Mapped[str] = mapped_column(String(60), primary_key=True)
    state: Mapped[str] = mapped_column(String(40))
    active: Mapped[bool] = mapped_column(Boolean)
    priority: Mapped[str] = mapped_column(String(20))
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    limit_value: Mapped[float | None] = mapped_column(Float, nullable=True)
    message: Mapped[str] = mapped_column(Text)
    changed_us: Mapped[int] = mapped_column(BigInteger)
    """Time of the last transition [µs]"""
    activated_us: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    """Start of the current activation (event time) [µs]"""
    acked_us: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    """When the current activation was acknowledged [µs]"""
    shelved_until_us: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    shelved_by: Mapped[str | None] = mapped_column(String(200), nullable=True)
    shelve_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    out_of_service: Mapped[bool] = mapped_column(Boolean)
    shelve_one_shot: Mapped[bool] = mapped_column(Boolean, default=False)
    """Shelved until the alarm next returns to normal (OPC UA Part 9 OneShotShelve)"""
    activations: Mapped[str] = mapped_column(Text)
    """Comma-separated recent activation times [µs], for chattering detection"""


class JournalRow(Base):
    """Append-only alarm journal: every transition and operator action."""

    __tablename__ = "alarm_journal"

    id: Mapped[int] = mapped_column(BigInteger().with_variant(Integer, "sqlite"), primary_key=True)
    feeder_id: Mapped[int] = mapped_column(Integer)
    rule: Mapped[str] = mapped_column(String(60))
    event: Mapped[str] = mapped_column(String(40))
    state: Mapped[str] = mapped_column(String(40))
    priority: Mapped[str] = mapped_column(String(20))
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    limit_value: Mapped[float | None] = mapped_column(Float, nullable=True)
    actor: Mapped[str] = mapped_column(String(200))
    message: Mapped[str] = mapped_column(Text)
    event_us: Mapped[int] = mapped_column(BigInteger)
    recorded_us: Mapped[int] = mapped_column(BigInteger)


class RuleStateRow(Base):
    """The alarm engine's per-feeder rule state (timers, windows), persisted with transitions."""

    __tablename__ = "rule_state"

    feeder_id: Mapped[int] = mapped_column(ForeignKey("feeders.id", ondelete="CASCADE"),
                                           primary_key=True)
    state: Mapped[dict[str, Any]] = mapped_column(JSON)
    updated_us: Mapped[int] = mapped_column(BigInteger)
    learner: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True, deferred=True)
    """The band learner's history, written only when it changes (at most once per minute)"""
    context_version: Mapped[int] = mapped_column(BigInteger, server_default="0")
    """A stamp the database's triggers change whenever the feeder's feedstock assignments,
    calibrations or alarm rows, the feeder or one of its feedstocks change (migration 0010):
    what the alarm engine keeps of them is good while it has not moved"""


class SubscriptionRow(Base):
    __tablename__ = "webhook_subscriptions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    url: Mapped[str] = mapped_column(Text)
    secret: Mapped[str] = mapped_column(Text)
    format: Mapped[str] = mapped_column(String(20))
    filters: Mapped[dict[str, Any]] = mapped_column(JSON)
    enabled: Mapped[bool] = mapped_column(Boolean)
    disabled_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_us: Mapped[int] = mapped_column(BigInteger)


class OutboxRow(Base):
    """One webhook message for one subscription; ``message_id`` is the stable webhook-id."""

    __tablename__ = "outbox"

    id: Mapped[int] = mapped_column(BigInteger().with_variant(Integer, "sqlite"), primary_key=True)
    subscription_id: Mapped[int] = mapped_column(
        ForeignKey("webhook_subscriptions.id", ondelete="CASCADE"))
    message_id: Mapped[str] = mapped_column(String(64), unique=True)
    ordering_key: Mapped[str] = mapped_column(String(120))
    body: Mapped[str] = mapped_column(Text)
    status: Mapped[str] = mapped_column(String(20))
    attempts: Mapped[int] = mapped_column(Integer)
    next_attempt_us: Mapped[int] = mapped_column(BigInteger)
    created_us: Mapped[int] = mapped_column(BigInteger)
    delivered_us: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    last_status: Mapped[int | None] = mapped_column(Integer, nullable=True)
    last_error: Mapped[str | None] = mapped_column(Text, nullable=True)


class DeliveryAttemptRow(Base):
    __tablename__ = "delivery_attempts"

    id: Mapped[int] = mapped_column(BigInteger().with_variant(Integer, "sqlite"), primary_key=True)
    outbox_id: Mapped[int] = mapped_column(ForeignKey("outbox.id", ondelete="CASCADE"))
    attempt: Mapped[int] = mapped_column(Integer)
    sent_us: Mapped[int] = mapped_column(BigInteger)
    duration_ms: Mapped[float] = mapped_column(Float)
    status_code: Mapped[int | None] = mapped_column(Integer, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)


# ------------------------------------------------------------------------- history (0006)


class _RollupColumns:
    """min, max, sum and count of one channel's readings in one bucket (service/history).

    Keyed like ``readings``, and like it with no foreign key to ``feeders`` (migration 0009): a
    rollup row is derived from stored readings, and checking the key cost a query per new
    bucket. ``service.feeders.delete_feeder`` deletes a feeder's rollups with its readings.
    """

    __table_args__ = {"sqlite_with_rowid": False}  # noqa: RUF012 - SQLAlchemy's own protocol

    feeder_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    channel: Mapped[int] = mapped_column(SmallInteger, primary_key=True)
    bucket_us: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    """Start of the bucket, a multiple of the level's width [µs since the epoch]"""
    min_value: Mapped[float] = mapped_column(Float)
    max_value: Mapped[float] = mapped_column(Float)
    sum_value: Mapped[float] = mapped_column(Float)
    value_count: Mapped[int] = mapped_column(Integer)


class Rollup5sRow(_RollupColumns, Base):
    __tablename__ = "readings_5s"


class Rollup10sRow(_RollupColumns, Base):
    __tablename__ = "readings_10s"


class Rollup1mRow(_RollupColumns, Base):
    __tablename__ = "readings_1m"


class Rollup10mRow(_RollupColumns, Base):
    __tablename__ = "readings_10m"


class Rollup1hRow(_RollupColumns, Base):
    __tablename__ = "readings_1h"


ROLLUP_ROWS = (Rollup5sRow, Rollup10sRow, Rollup1mRow, Rollup10mRow, Rollup1hRow)
"""The rollup levels' tables, finest first (``service.history.levels.LEVELS``)"""


class HorizonRow(Base):
    """From when a feeder's history at one level is complete: older rows were pruned."""

    __tablename__ = "history_horizons"

    feeder_id: Mapped[int] = mapped_column(ForeignKey("feeders.id", ondelete="CASCADE"),
                                           primary_key=True)
    level: Mapped[str] = mapped_column(String(8), primary_key=True)
    """``raw``, ``1s``, ``10s``, ``1m``, ``10m`` or ``1h``"""
    kept_from_us: Mapped[int] = mapped_column(BigInteger)
    """Rows before this were deleted by retention [µs since the epoch]"""
