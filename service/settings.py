"""Service settings, from ``PLUGWATCH_*`` environment variables (pydantic-settings).

Read once through the cached :func:`get_settings`; tests build :class:`Settings` directly.
"""

from __future__ import annotations

from functools import lru_cache
from itertools import pairwise
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from core.errors import PlugWatchError
from core.limits import MAX_BATCH_READINGS
from service.history.levels import LEVEL_NAMES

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
    host: str = Field("127.0.0.1", description="Address plugwatch serve binds")
    port: int = Field(8000, ge=1, le=65535, description="Port plugwatch serve binds")
    max_body_bytes: int = Field(16 * 1024 * 1024, gt=0, description="Largest request body [B]")
    max_batch_readings: int = Field(MAX_BATCH_READINGS, gt=0, le=MAX_BATCH_READINGS,
                                    description="Largest readings batch")
    future_tolerance_s: float = Field(300.0, ge=0, description="How far ahead of the server "
                                      "clock a reading's time may be [s]")
    sqlite_busy_timeout_s: float = Field(10.0, gt=0, description="SQLite busy timeout [s]")
    alarms_enabled: bool = Field(True, description="Evaluate alarm rules as readings arrive")
    dispatch_in_serve: bool = Field(True, description="plugwatch serve delivers webhooks too")
    webhook_timeout_s: float = Field(15.0, gt=0, description="Webhook request timeout [s]")
    webhook_retry_schedule_s: str = Field("1,5,30,120,600,1800,3600", description="Delays "
                                          "before each webhook retry, comma-separated [s]")
    webhook_jitter_fraction: float = Field(0.2, ge=0, lt=1, description="Retry jitter [-]")
    retention_raw_days: float = Field(30.0, ge=0, description="Raw readings kept [d]; 0: all")
    retention_1s_days: float = Field(90.0, ge=0, description="1 s rollups kept [d]; 0: all")
    retention_10s_days: float = Field(365.0, ge=0, description="10 s rollups kept [d]; 0: all")
    retention_1m_days: float = Field(1826.0, ge=0, description="1 min rollups kept [d]; 0: all")
    retention_10m_days: float = Field(3652.0, ge=0,
                                      description="10 min rollups kept [d]; 0: all")
    retention_1h_days: float = Field(0.0, ge=0, description="1 h rollups kept [d]; 0: all")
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
        """Days kept per level (``raw``, ``1s`` … ``1h``); 0 keeps everything [d]"""
        return dict(zip(LEVEL_NAMES, (self.retention_raw_days, self.retention_1s_days,
                                      self.retention_10s_days, self.retention_1m_days,
                                      self.retention_10m_days, self.retention_1h_days),
                        strict=True))

    @model_validator(mode="after")
    def _check_retention(self) -> Settings:
        kept = [days or float("inf") for days in self.retention_days.values()]
        if any(finer > coarser for finer, coarser in pairwise(kept)):
            raise ValueError("PLUGWATCH_RETENTION_*_DAYS must not fall from raw to 1s, 10s, "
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
