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

    feeder_id: Mapped[int] = mapped_column(ForeignKey("feeders.id", ondelete="CASCADE"),
                                           primary_key=True)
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
