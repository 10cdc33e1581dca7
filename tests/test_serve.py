"""`plugwatch serve` as a user runs it: a real uvicorn process on SQLite, driven over HTTP."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import httpx

from service.db import upgrade

EXE = str(Path(sys.executable).with_name("plugwatch"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def env_for(data_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLUGWATCH_")}
    return {**env, "PLUGWATCH_DATA_DIR": str(data_dir)}


def test_serve_refuses_a_schema_behind_head(tmp_path: Path) -> None:
    done = subprocess.run([EXE, "serve"], env=env_for(tmp_path), capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "run `plugwatch db upgrade`" in done.stderr


def test_production_mode_refuses_the_default_secret(tmp_path: Path) -> None:
    env = {**env_for(tmp_path), "PLUGWATCH_MODE": "production"}
    done = subprocess.run([EXE, "db", "upgrade"], env=env, capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 2 and "PLUGWATCH_SECRET_KEY" in done.stderr


def test_demo_service_end_to_end(tmp_path: Path) -> None:
    env, port = env_for(tmp_path), free_port()
    subprocess.run([EXE, "db", "upgrade"], env=env, check=True, capture_output=True, timeout=60)
    proc = subprocess.Popen([EXE, "serve", "--demo", "--port", str(port)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        key = None
        deadline = time.monotonic() + 30
        while key is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            match = re.search(r"admin API key \(shown once\): (\S+)", line)
            key = match.group(1) if match else None
        assert key, "serve --demo printed no key"
        headers = {"Authorization": f"Bearer {key}"}
        base = f"http://127.0.0.1:{port}"
        for _ in range(100):
            try:
                if httpx.get(f"{base}/readyz").status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.1)
        (feeder,) = httpx.get(f"{base}/v1/feeders", headers=headers).json()
        now = datetime.now(UTC).isoformat()
        r = httpx.post(f"{base}/v1/readings", headers=headers, json={"readings": [
            {"feeder_id": feeder["id"], "time": now, "channel": "reactor_pressure_pa",
             "value": 273000.0}]})
        assert r.json()["stored"] == 1
        prediction = httpx.get(f"{base}/v1/feeders/{feeder['id']}/prediction",
                               headers=headers).json()
        assert prediction["result"]["torque_nm"]["total"] > 0
        assert httpx.get(f"{base}/docs").status_code == 200
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def test_the_development_secret_will_not_listen_beyond_loopback(tmp_path: Path) -> None:
    env = env_for(tmp_path)
    upgrade(f"sqlite:///{tmp_path / 'plugwatch.db'}")
    done = subprocess.run([EXE, "serve", "--host", "0.0.0.0", "--port", str(free_port())],
                          env=env, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "PLUGWATCH_SECRET_KEY" in done.stderr
