"""The control room's HTML routes (outside ``/v1``, not in the OpenAPI document) and its static
files. A page holds no data: its script asks ``GET /v1/session`` and sends the browser to
``/signin`` without one, so the pages themselves need no key."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, RedirectResponse, Response
from starlette.staticfiles import StaticFiles

STATIC_DIR = Path(__file__).with_name("static")
"""The pages, their scripts and the vendored chart library (package data)"""
PAGE_HEADERS = {
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "same-origin",
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data: blob:; "
                               "style-src 'self' 'unsafe-inline'; frame-ancestors 'none'",
}
"""Pages load nothing from elsewhere and are never framed"""

router = APIRouter(include_in_schema=False)
static = StaticFiles(directory=STATIC_DIR)


def _page(name: str) -> FileResponse:
    return FileResponse(STATIC_DIR / name, media_type="text/html", headers=PAGE_HEADERS)


@router.get("/")
def overview_page() -> FileResponse:
    """The plant overview: one tile per feeder."""
    return _page("overview.html")


@router.get("/signin")
def signin_page() -> FileResponse:
    return _page("signin.html")


@router.get("/alarms")
def alarms_page() -> FileResponse:
    """The alarm summary, shelved and out-of-service lists, journal and KPIs."""
    return _page("alarms.html")


@router.get("/feeders/{feeder_id}")
def feeder_page(feeder_id: int) -> FileResponse:
    """One feeder: trends, model profile, feedstock and calibration."""
    return _page("feeder.html")


@router.get("/feeders")
def feeders_index() -> RedirectResponse:
    return RedirectResponse("/", status_code=307)


@router.get("/static/{path:path}")
async def static_file(path: str, request: Request) -> Response:
    """A file of ``static/`` (path traversal and missing files are 404, by StaticFiles)."""
    return await static.get_response(path, request.scope)
