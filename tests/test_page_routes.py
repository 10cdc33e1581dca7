"""The control room's HTML routes and static files: served without a key (a page holds no
data), locked to this origin, shipped as package data, the vendored uPlot with its licence."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.web.routes import STATIC_DIR

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(("path", "title"), [("/", "Plant overview"), ("/alarms", "Alarm summary"),
                                             ("/feeders/1", "Feeder"), ("/signin", "Sign in")])
def test_every_page_is_html_from_this_origin_only(client: TestClient, path: str,
                                                  title: str) -> None:
    page = client.get(path)
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assert f"<title>{title}" in page.text
    assert "default-src 'self'" in page.headers["content-security-policy"]
    assert page.headers["x-frame-options"] == "DENY"
    assert "http://" not in page.text and "https://" not in page.text  # nothing from elsewhere


def test_the_pages_stay_out_of_the_api_document(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    assert not [p for p in paths if not p.startswith(("/v1/", "/healthz", "/readyz", "/metrics"))]


def test_static_files_and_no_way_out_of_their_folder(client: TestClient) -> None:
    script = client.get("/static/vendor/uPlot.iife.min.js")
    assert script.status_code == 200 and "uPlot" in script.text[:2000]
    assert client.get("/static/common.js").headers["content-type"].startswith(
        ("text/javascript", "application/javascript"))
    assert client.get("/static/nothing.js").status_code == 404
    assert client.get("/static/../routes.py").status_code == 404
    assert client.get("/static/%2e%2e/routes.py").status_code == 404


def test_the_vendored_chart_library_keeps_its_licence() -> None:
    licence = (STATIC_DIR / "vendor" / "uPlot.LICENSE").read_text()
    assert "MIT" in licence or "Permission is hereby granted" in licence
    assert "1.6.32" in (STATIC_DIR / "vendor" / "README.md").read_text()


def test_every_static_file_ships_as_package_data() -> None:
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["service.web"]
    files = [p.relative_to(STATIC_DIR.parent).as_posix() for p in STATIC_DIR.rglob("*")
             if p.is_file()]
    assert len(files) > 10
    missing = [f for f in files if not any(fnmatch.fnmatch(f, g) for g in globs)]
    assert not missing, f"add to [tool.setuptools.package-data] service.web: {missing}"
