"""A real ``plugwatch serve --demo`` process for tests that drive the service over HTTP: on a
free port, on its own database (a SQLite file, or a fresh PostgreSQL database dropped after)."""

from __future__ import annotations

import re
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

from conftest import _pg_admin
from test_serve import env_for, free_port

EXE = str(Path(sys.executable).with_name("plugwatch"))


@dataclass(frozen=True)
class Served:
    base: str
    """http://127.0.0.1:<port>"""
    admin_key: str
    """The admin key serve --demo printed"""
    database_url: str
    env: dict[str, str]
    """The environment the process runs with (for CLI commands on the same database)"""
    log_path: Path
    """Where its output goes"""

    @property
    def admin(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.admin_key}"}


@contextmanager
def database(engine: str, folder: Path) -> Iterator[str]:
    """A fresh, empty database on ``engine`` (sqlite or postgresql)."""
    if engine == "sqlite":
        yield f"sqlite:///{folder / 'served.db'}"
        return
    name = f"plugwatch_served_{uuid.uuid4().hex[:10]}"
    with _pg_admin() as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    finally:
        with _pg_admin() as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@contextmanager
def served(database_url: str, folder: Path, **settings: str) -> Iterator[Served]:
    """``plugwatch db upgrade`` then ``plugwatch serve --demo --simulate none`` until the block
    ends; ``settings`` are more PLUGWATCH_* variables (``webhook_allow_private="..."``)."""
    env = {**env_for(folder), "PLUGWATCH_DATABASE_URL": database_url,
           "PLUGWATCH_DISPATCH_IN_SERVE": "false",
           **{f"PLUGWATCH_{k.upper()}": v for k, v in settings.items()}}
    subprocess.run([EXE, "db", "upgrade"], env=env, check=True, capture_output=True, timeout=120)
    port = free_port()
    log_path = folder / f"serve-{port}.log"
    with log_path.open("w") as log:  # a file, not a pipe: a full pipe would stall the server
        proc = subprocess.Popen([EXE, "serve", "--demo", "--simulate", "none", "--port",
                                 str(port)], env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        key = _printed_key(proc, log_path)
        base = f"http://127.0.0.1:{port}"
        _wait_ready(base)
        yield Served(base, key, database_url, env, log_path)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _printed_key(proc: subprocess.Popen[bytes], log_path: Path) -> str:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        match = re.search(r"admin API key \(shown once\): (\S+)", log_path.read_text())
        if match:
            return match.group(1)
        assert proc.poll() is None, f"plugwatch serve exited: {log_path.read_text()[-2000:]}"
        time.sleep(0.05)
    raise AssertionError("plugwatch serve printed no key within 60 s")


def _wait_ready(base: str) -> None:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"{base} never became ready")
