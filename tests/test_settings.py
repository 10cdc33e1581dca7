"""Settings from PLUGWATCH_* variables; production refuses the default secret."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from service.settings import Settings, SettingsError, check_bind, get_settings, load_settings


def test_environment_is_read(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PLUGWATCH_DATABASE_URL", "postgresql+psycopg://u@h/db")
    monkeypatch.setenv("PLUGWATCH_PORT", "9001")
    s = Settings()
    assert s.resolved_database_url == "postgresql+psycopg://u@h/db" and s.port == 9001


def test_sqlite_is_the_embedded_default(tmp_path: object) -> None:
    s = Settings(data_dir=tmp_path)
    assert s.resolved_database_url == f"sqlite:///{tmp_path}/plugwatch.db"


def test_production_refuses_default_or_short_secrets() -> None:
    with pytest.raises(ValidationError, match="PLUGWATCH_SECRET_KEY"):
        Settings(mode="production")
    with pytest.raises(ValidationError, match="PLUGWATCH_SECRET_KEY"):
        Settings(mode="production", secret_key="short")
    assert Settings(mode="production", secret_key="x" * 40).mode == "production"


def test_new_settings_and_their_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    s = Settings()
    assert (s.sqlite_synchronous, s.webhook_allow_private, s.can_dbc_dir) == ("FULL", "", None)
    assert s.webhook_destinations.hosts == frozenset() and s.webhook_destinations.networks == ()
    monkeypatch.setenv("PLUGWATCH_SQLITE_SYNCHRONOUS", "NORMAL")
    monkeypatch.setenv("PLUGWATCH_WEBHOOK_ALLOW_PRIVATE", "10.0.0.0/8,hooks.plant.local")
    monkeypatch.setenv("PLUGWATCH_CAN_DBC_DIR", "/etc/plugwatch/dbc")
    s = Settings()
    assert s.sqlite_synchronous == "NORMAL" and str(s.can_dbc_dir) == "/etc/plugwatch/dbc"
    assert s.webhook_destinations.hosts == frozenset({"hooks.plant.local"})
    monkeypatch.setenv("PLUGWATCH_SQLITE_SYNCHRONOUS", "SOMETIMES")
    with pytest.raises(ValidationError, match="sqlite_synchronous"):
        Settings()


@pytest.mark.parametrize(("host", "allowed"), [
    ("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("[::1]", True),
    ("localhost", True), ("0.0.0.0", False), ("::", False), ("192.168.1.5", False),
    ("plant-server", False)])
def test_the_development_secret_serves_only_on_loopback(host: str, allowed: bool) -> None:
    if allowed:
        check_bind(Settings(), host)
    else:
        with pytest.raises(SettingsError, match="development secret only serves on loopback"):
            check_bind(Settings(), host)
    check_bind(Settings(secret_key="x" * 40), host)  # a private secret serves anywhere


def test_the_retired_1_s_retention_setting_is_refused_with_its_replacement(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Since migration 0008 the finest rollup is 5 s: an operator's old variable must not be
    ignored (it would keep days they no longer asked for), but named with the fix."""
    monkeypatch.setenv("PLUGWATCH_RETENTION_1S_DAYS", "30")
    get_settings.cache_clear()
    try:
        with pytest.raises(SettingsError, match=r"PLUGWATCH_RETENTION_1S_DAYS is no longer read"
                                                r".*set PLUGWATCH_RETENTION_5S_DAYS"):
            load_settings()
    finally:
        get_settings.cache_clear()
    monkeypatch.setenv("PLUGWATCH_RETENTION_5S_DAYS", "30")
    monkeypatch.delenv("PLUGWATCH_RETENTION_1S_DAYS")
    assert Settings().retention_days["5s"] == 30.0
