"""A real ``plugwatch serve --demo`` process for tests that drive the service over HTTP: on a
free port, on its own database (a SQLite file, or a fresh PostgreSQL database dropped after)."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

import httpx

from cli import main
from conftest import _pg_admin
from service.db import upgrade
from service.settings import get_settings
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
def served(database_url: str, folder: Path, workers: int = 1,
           **settings: str) -> Iterator[Served]:
    """``plugwatch db upgrade`` then ``plugwatch serve --demo --simulate none [--workers N]``
    until the block ends; ``settings`` are more PLUGWATCH_* variables
    (``webhook_allow_private="..."``)."""
    env = {**env_for(folder), "PLUGWATCH_DATABASE_URL": database_url,
           "PLUGWATCH_DISPATCH_IN_SERVE": "false",
           **{f"PLUGWATCH_{k.upper()}": v for k, v in settings.items()}}
    upgrade(database_url)
    port = free_port()
    log_path = folder / f"serve-{port}.log"
    with log_path.open("w") as log:  # a file, not a pipe: a full pipe would stall the server
        proc = subprocess.Popen([EXE, "serve", "--demo", "--simulate", "none", "--port",
                                 str(port), "--workers", str(workers)], env=env, stdout=log,
                                stderr=subprocess.STDOUT)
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
    deadline = time.monotonic() + 60  # a loaded machine starting several workers
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"{base} never became ready")


def run_cli(argv: list[str], **settings: str) -> tuple[int, str, str]:
    """``plugwatch ARGV`` in this process with PLUGWATCH_* ``settings`` (``database_url=...``):
    its exit code, standard output and standard error."""
    saved = {k: v for k, v in os.environ.items() if k.startswith("PLUGWATCH_")}
    out, err = io.StringIO(), io.StringIO()
    try:
        for name in saved:
            del os.environ[name]
        os.environ.update({f"PLUGWATCH_{k.upper()}": v for k, v in settings.items()})
        get_settings.cache_clear()
        with redirect_stdout(out), redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exit_:  # argparse refuses a command line this way
                code = int(exit_.code or 0)
    finally:
        for name in [k for k in os.environ if k.startswith("PLUGWATCH_")]:
            del os.environ[name]
        os.environ.update(saved)
        get_settings.cache_clear()
    return code, out.getvalue(), err.getvalue()
