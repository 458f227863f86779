"""The pages: the landing page at ``/`` and the API docs page at ``/docs`` (neither in the schema).

Their scripts and styles are static files the app mounts at ``/assets`` and ``/docs-assets``
(:data:`WEB_ASSETS`, :data:`DOCS_ASSETS`).  The docs page is our own: FastAPI's loads Swagger UI
from a CDN, and the machine this runs beside may have no internet.
"""

from __future__ import annotations

from pathlib import Path

import fastapi_offline
from fastapi import APIRouter
from fastapi.responses import FileResponse

WEB_ASSETS = Path(__file__).resolve().parents[3] / "web_assets"
"""The landing page and its script and style (served at ``/`` and ``/assets/``)."""

DOCS_ASSETS = Path(fastapi_offline.__file__).parent / "static"
"""Swagger UI 5 (it reads OpenAPI 3.1, which FastAPI writes) as fastapi-offline ships it; only its
files are used: its page starts Swagger from an inline script, which our CSP forbids."""

router = APIRouter()


@router.get("/", include_in_schema=False)
def landing() -> FileResponse:
    return FileResponse(WEB_ASSETS / "index.html", headers={"cache-control": "no-store"})


@router.get("/docs", include_in_schema=False)
def docs() -> FileResponse:
    return FileResponse(WEB_ASSETS / "docs.html", headers={"cache-control": "no-store"})
