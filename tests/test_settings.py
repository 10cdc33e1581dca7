"""Settings from PLUGWATCH_* variables; production refuses the default secret."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from service.settings import Settings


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
