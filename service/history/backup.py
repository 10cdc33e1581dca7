"""``plugwatch db backup FILE``: a consistent copy of the SQLite database while it is in use.

SQLite's online backup API (``sqlite3.Connection.backup``) copies the pages in one step from
one read transaction: in WAL mode that snapshot never blocks the service's writers, and a
write made meanwhile is simply not in the copy (it is in the next one). The copy is written
beside the target and renamed into place when complete, so ``FILE`` is never half a database.
PostgreSQL has its own tools (``pg_dump``, ``pg_basebackup``; see the README).
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

from sqlalchemy.engine import make_url

from service.db import is_sqlite
from service.errors import ServiceError


class BackupError(ServiceError):
    """A backup that cannot be made (not SQLite, target in the way)."""


def backup_sqlite(url: str, target: Path, *, overwrite: bool = False) -> int:
    """Copy the SQLite database at ``url`` to ``target``; returns the copy's size [B]."""
    if not is_sqlite(url):
        raise BackupError("db backup copies the embedded SQLite database; back PostgreSQL up "
                          "with pg_dump or pg_basebackup (see the README)")
    source = make_url(url).database
    if not source or source == ":memory:" or not Path(source).is_file():
        raise BackupError(f"no SQLite database file at {source!r}")
    if target.exists() and not overwrite:
        raise BackupError(f"{target}: already exists (pass --force to replace it)")
    partial = target.with_name(target.name + ".partial")
    partial.unlink(missing_ok=True)
    with sqlite3.connect(source) as live, sqlite3.connect(partial) as copy:
        live.backup(copy)
    live.close()
    copy.close()
    os.replace(partial, target)
    return target.stat().st_size
