"""Service settings, from ``PLUGWATCH_*`` environment variables (pydantic-settings).

Read once through the cached :func:`get_settings`; tests build :class:`Settings` directly.
"""

from __future__ import annotations

import ipaddress
from functools import lru_cache
from itertools import pairwise
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from core.errors import PlugWatchError
from core.limits import FUTURE_TOLERANCE_S, MAX_BATCH_READINGS
from service.history.levels import LEVEL_NAMES
from service.webhooks.destinations import DestinationPolicy

DEV_SECRET = "plugwatch-development-secret-do-not-use-in-production"


class Settings(BaseSettings):
    """Every setting the service reads; see the README's settings table."""

    model_config = SettingsConfigDict(env_prefix="PLUGWATCH_", extra="ignore")

    mode: Literal["development", "production"] = Field(
        "development", description="production refuses default secrets")
    data_dir: Path = Field(Path("data"), description="Where the embedded SQLite file lives")
    database_url: str | None = Field(
        None, description="SQLAlchemy URL; default sqlite:///<data_dir>/plugwatch.db. "
        "PostgreSQL: postgresql+psycopg://user:password@host:5432/db")
    secret_key: str = Field(DEV_SECRET, description="Server secret that peppers API-key hashes")
    session_ttl_s: float = Field(43200.0, gt=0, le=30 * 86400, description="How long a "
                                 "browser session (POST /v1/session) lasts, never past its "
                                 "key's expiry [s]")
    events_ping_s: float = Field(15.0, gt=0, le=300, description="How often an event stream "
                                 "(GET /v1/events) sends `: ping` and checks its key again [s]")
    cache_ttl_s: float = Field(1.0, ge=0, le=60, description="How long a process trusts a "
                               "verified key or session, and a feeder's prediction and status, "
                               "against changes made by other processes; its own commits "
                               "refresh them at once (0: no cache) [s]")
    host: str = Field("127.0.0.1", description="Address plugwatch serve binds")
    port: int = Field(8000, ge=1, le=65535, description="Port plugwatch serve binds")
    max_body_bytes: int = Field(16 * 1024 * 1024, gt=0, description="Largest request body [B]")
    max_batch_readings: int = Field(MAX_BATCH_READINGS, gt=0, le=MAX_BATCH_READINGS,
                                    description="Largest readings batch")
    future_tolerance_s: float = Field(FUTURE_TOLERANCE_S, ge=0, description="How far ahead of "
                                      "the server clock a reading's time may be [s]")
    sqlite_busy_timeout_s: float = Field(10.0, gt=0, description="SQLite busy timeout [s]")
    sqlite_synchronous: Literal["OFF", "NORMAL", "FULL", "EXTRA"] = Field(
        "FULL", description="SQLite's synchronous pragma: FULL makes every acknowledged batch "
        "survive a power loss (docs/storage.md); NORMAL survives a crash of the process only")
    alarms_enabled: bool = Field(True, description="Evaluate alarm rules as readings arrive")
    dispatch_in_serve: bool = Field(True, description="plugwatch serve delivers webhooks too")
    webhook_wake_on_commit: bool = Field(
        True, description="A dispatcher wakes when a commit queues a message (PostgreSQL "
        "NOTIFY; SQLite: in-process); false: it only polls (a baseline for benchmarks)")
    webhook_timeout_s: float = Field(15.0, gt=0, description="Webhook request timeout [s]")
    webhook_retry_schedule_s: str = Field("1,5,30,120,600,1800,3600", description="Delays "
                                          "before each webhook retry, comma-separated [s]")
    webhook_jitter_fraction: float = Field(0.2, ge=0, lt=1, description="Retry jitter [-]")
    webhook_allow_private: str = Field(
        "", description="Host names and networks (CIDR) webhooks may reach although they are "
        "loopback, private, link-local or otherwise not public, comma-separated")
    can_dbc_dir: Path | None = Field(None, description="Directory a CAN adapter's DBC file must "
                                     "lie in; default: the shipped adapters/dbc")

    @property
    def webhook_destinations(self) -> DestinationPolicy:
        """Where webhooks may go besides public addresses"""
        return DestinationPolicy.parse(self.webhook_allow_private)

    @model_validator(mode="after")
    def _check_destinations(self) -> Settings:
        try:
            self.webhook_destinations  # noqa: B018 - parsing is the check
        except ValueError as error:
            raise ValueError(f"PLUGWATCH_WEBHOOK_ALLOW_PRIVATE: {error}") from None
        return self
    integrations_poll_s: float = Field(0.25, gt=0, le=60, description="How often the OPC UA, "
                                       "Modbus and MQTT publishers refresh the live state [s]")
    opcua_enabled: bool = Field(False, description="plugwatch serve runs the OPC UA server")
    opcua_endpoint: str = Field("opc.tcp://127.0.0.1:4840/plugwatch/",
                                description="OPC UA endpoint URL the server binds")
    modbus_enabled: bool = Field(False, description="plugwatch serve runs the Modbus TCP server")
    modbus_host: str = Field("127.0.0.1", description="Address the Modbus TCP server binds")
    modbus_port: int = Field(5020, ge=1, le=65535, description="Port of the Modbus TCP server")
    modbus_writable: bool = Field(False, description="Accept the acknowledge register's writes "
                                  "(otherwise every write is refused)")
    mqtt_publish_enabled: bool = Field(False, description="plugwatch serve publishes alarm "
                                       "transitions and live state to MQTT")
    mqtt_host: str = Field("127.0.0.1", description="MQTT broker the publisher connects to")
    mqtt_port: int = Field(1883, ge=1, le=65535, description="MQTT broker port")
    mqtt_topic_prefix: str = Field("plugwatch", min_length=1,
                                   description="First level of every published topic")
    retention_raw_days: float = Field(30.0, ge=0, description="Raw readings kept [d]; 0: all")
    retention_5s_days: float = Field(180.0, ge=0, description="5 s rollups kept [d]; 0: all")
    retention_10s_days: float = Field(365.0, ge=0, description="10 s rollups kept [d]; 0: all")
    retention_1m_days: float = Field(1826.0, ge=0, description="1 min rollups kept [d]; 0: all")
    retention_10m_days: float = Field(3652.0, ge=0,
                                      description="10 min rollups kept [d]; 0: all")
    retention_1h_days: float = Field(0.0, ge=0, description="1 h rollups kept [d]; 0: all")
    retention_1s_days: float | None = Field(None, description="Read only to refuse it: the 1 s "
                                            "level became 5 s in migration 0008")
    retention_interval_s: float = Field(3600.0, ge=0, description="How often plugwatch serve "
                                        "applies retention and creates partitions [s]; 0: never")

    @property
    def webhook_schedule(self) -> tuple[float, ...]:
        """The retry schedule as numbers [s]"""
        return tuple(float(p) for p in self.webhook_retry_schedule_s.split(",") if p.strip())

    @model_validator(mode="after")
    def _check_schedule(self) -> Settings:
        try:
            schedule = self.webhook_schedule
        except ValueError:
            raise ValueError("PLUGWATCH_WEBHOOK_RETRY_SCHEDULE_S must be comma-separated "
                             "seconds, e.g. 1,5,30") from None
        if any(s < 0 for s in schedule):
            raise ValueError("PLUGWATCH_WEBHOOK_RETRY_SCHEDULE_S must not be negative")
        return self

    @property
    def retention_days(self) -> dict[str, float]:
        """Days kept per level (``raw``, ``5s`` … ``1h``); 0 keeps everything [d]"""
        return dict(zip(LEVEL_NAMES, (self.retention_raw_days, self.retention_5s_days,
                                      self.retention_10s_days, self.retention_1m_days,
                                      self.retention_10m_days, self.retention_1h_days),
                        strict=True))

    @model_validator(mode="after")
    def _check_retention(self) -> Settings:
        if self.retention_1s_days is not None:  # silently ignored, it would keep the old days
            raise ValueError("PLUGWATCH_RETENTION_1S_DAYS is no longer read: the finest rollup "
                             "level is 5 s since migration 0008; set "
                             "PLUGWATCH_RETENTION_5S_DAYS instead")
        kept = [days or float("inf") for days in self.retention_days.values()]
        if any(finer > coarser for finer, coarser in pairwise(kept)):
            raise ValueError("PLUGWATCH_RETENTION_*_DAYS must not fall from raw to 5s, 10s, "
                             "1m, 10m, 1h: a level is computed from the one below it")
        return self

    @model_validator(mode="after")
    def _refuse_default_secret(self) -> Settings:
        if self.mode == "production" and (self.secret_key == DEV_SECRET
                                          or len(self.secret_key) < 32):
            raise ValueError("PLUGWATCH_SECRET_KEY must be set to a private value of at least "
                             "32 characters in production mode")
        return self

    @property
    def resolved_database_url(self) -> str:
        """The database URL, with the embedded SQLite default filled in."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'plugwatch.db').resolve()}"


@lru_cache
def get_settings() -> Settings:
    """The process's settings (cached)."""
    return Settings()


class SettingsError(PlugWatchError):
    """``PLUGWATCH_*`` settings that cannot be used (names the setting and the reason)."""


def load_settings() -> Settings:
    """:func:`get_settings`, with a bad variable reported as one :class:`SettingsError` line."""
    try:
        return get_settings()
    except ValidationError as error:
        detail = error.errors()[0]
        field = ".".join(str(p) for p in detail["loc"]) or "settings"
        raise SettingsError(f"settings: {field}: {detail['msg']}") from None


LOOPBACK_NAMES = frozenset({"localhost", "localhost.", "ip6-localhost"})


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a bind address) is loopback only: 127.0.0.0/8, ::1 or localhost."""
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_bind(settings: Settings, host: str) -> None:
    """Refuse to serve beyond loopback with the development secret: it is public (it is in the
    source), and a service others can reach must pepper its key hashes with a secret of its
    own."""
    if settings.secret_key == DEV_SECRET and not is_loopback(host):
        raise SettingsError(f"settings: secret_key: the development secret only serves on "
                            f"loopback (127.0.0.1, ::1, localhost), not {host}; set "
                            "PLUGWATCH_SECRET_KEY to a private value of at least 32 characters")
