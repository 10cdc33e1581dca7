"""Database engines, sessions and the Alembic schema (the only way tables come to exist)."""

from __future__ import annotations

import threading
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

import migrations
from core.errors import PlugWatchError


class SchemaNotAtHeadError(PlugWatchError):
    """The database schema is missing or behind the code's migrations."""


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


SYNCHRONOUS = ("OFF", "NORMAL", "FULL", "EXTRA")
"""SQLite's synchronous levels (docs/storage.md says what each promises)"""


def make_engine(url: str, busy_timeout_s: float = 10.0, synchronous: str = "FULL") -> Engine:
    """An engine for ``url``; SQLite gets WAL, foreign keys, a busy timeout and the
    ``synchronous`` level (FULL: a committed transaction survives a power loss)."""
    if is_sqlite(url):
        if synchronous not in SYNCHRONOUS:
            raise ValueError(f"synchronous: one of {', '.join(SYNCHRONOUS)}, got {synchronous!r}")
        database = make_url(url).database
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"timeout": busy_timeout_s,
                                                  "check_same_thread": False})
        event.listen(engine, "connect", _sqlite_pragmas(busy_timeout_s, synchronous))
        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=10)


_WRITE_GATES: dict[str, threading.RLock] = {}
_GATES_GUARD = threading.Lock()


def write_gate(engine: Engine) -> AbstractContextManager[Any]:
    """The process-wide lock that bulk writers of one SQLite file take around a transaction
    (ingest batches, retention steps); on PostgreSQL a no-op.

    SQLite lets one writer at a time in and makes the others poll in its busy handler, whose
    sleeps grow to 100 ms: two writers taking turns can keep a waiting one asleep for hundreds
    of milliseconds. Waiting on a lock instead wakes the waiter the moment the holder is done.
    """
    if engine.dialect.name != "sqlite":
        return nullcontext()
    key = str(Path(engine.url.database or ":memory:").resolve())
    with _GATES_GUARD:
        return _WRITE_GATES.setdefault(key, threading.RLock())


def _sqlite_pragmas(busy_timeout_s: float, synchronous: str) -> Any:
    def on_connect(dbapi_connection: Any, _record: Any) -> None:
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA synchronous={synchronous}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
        cursor.close()

    return on_connect


def session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def alembic_config(url: str) -> Config:
    """Alembic configured for ``url``, with the packaged migrations."""
    config = Config()
    config.set_main_option("script_location", str(Path(migrations.__file__).parent))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def _run(url: str, action: Any, revision: str) -> None:
    engine = make_engine(url)
    try:
        with engine.begin() as connection:
            config = alembic_config(url)
            config.attributes["connection"] = connection
            action(config, revision)
    finally:
        engine.dispose()


def upgrade(url: str, revision: str = "head") -> None:
    """Apply migrations up to ``revision``."""
    _run(url, command.upgrade, revision)


def downgrade(url: str, revision: str = "base") -> None:
    """Revert migrations down to ``revision``."""
    _run(url, command.downgrade, revision)


def head_revision(url: str) -> str | None:
    return ScriptDirectory.from_config(alembic_config(url)).get_current_head()


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def check_schema(engine: Engine) -> None:
    """Raise :class:`SchemaNotAtHeadError` with the fix unless the schema is at head."""
    url = engine.url.render_as_string(hide_password=False)
    current, head = current_revision(engine), head_revision(url)
    if current != head:
        raise SchemaNotAtHeadError(
            f"database schema is at {current or 'nothing (empty database)'}, the code needs "
            f"{head}: run `plugwatch db upgrade`")
