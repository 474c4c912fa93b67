"""The browser page: ``/`` (one HTML, hash-routed), its files under ``/static/`` and Plotly.

Clinics are often offline, so everything the page needs is served from here: our own ES
modules and the ``plotly.min.js`` that ships inside the installed ``plotly`` package (no CDN,
nothing third-party committed). The page's Content-Security-Policy allows only this origin.
"""

from __future__ import annotations

import mimetypes
from functools import lru_cache
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

from app.errors import ApiError

__all__ = ["CSP", "STATIC_DIR", "router"]

router = APIRouter(tags=["ui"], include_in_schema=False)

STATIC_DIR = Path(__file__).resolve().parents[2] / "static"

# 'self' covers ws:/wss: to the same origin in current Chromium and Firefox (CSP Level 3).
CSP = ("default-src 'self'; frame-src 'self'; img-src 'self' data: blob:; "
       "style-src 'self' 'unsafe-inline'; script-src 'self'; connect-src 'self'; "
       "frame-ancestors 'none'; form-action 'self'; base-uri 'none'")

# ES modules are refused unless served with a JavaScript MIME type; some systems' mime tables
# lack .js or .mjs, so the types the page uses are fixed here.
_TYPES = {".js": "text/javascript", ".mjs": "text/javascript", ".css": "text/css",
          ".html": "text/html", ".svg": "image/svg+xml", ".png": "image/png",
          ".json": "application/json"}


def _page_headers() -> dict[str, str]:
    return {"Content-Security-Policy": CSP, "X-Frame-Options": "DENY",
            "X-Content-Type-Options": "nosniff", "Cache-Control": "no-store"}


@router.get("/")
def index() -> FileResponse:
    """The page; never cached, so a server update is seen on the next load."""
    page = STATIC_DIR / "index.html"
    if not page.is_file():
        raise ApiError(404, "no_page", "the dashboard page is not installed (static/ missing)")
    return FileResponse(page, media_type="text/html", headers=_page_headers())


@router.get("/static/{path:path}")
def static_file(path: str) -> FileResponse:
    """A file under ``static/``; anything resolving outside it (``..``, symlinks) is 404."""
    base = STATIC_DIR.resolve()
    try:  # a NUL byte (or a name the OS refuses) names no file either
        target = (base / path).resolve()
        found = target.is_relative_to(base) and target.is_file()
    except (ValueError, OSError):
        found = False
    if not found:
        raise ApiError(404, "not_found", f"no static file {path!r}")
    media = _TYPES.get(target.suffix.lower()) or mimetypes.guess_type(target.name)[0] \
        or "application/octet-stream"
    # no-cache: revalidate (ETag/Last-Modified) so a changed module is never served stale
    return FileResponse(target, media_type=media, headers={
        "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"})


@lru_cache(maxsize=1)
def _plotly_js() -> Path | None:
    try:
        import plotly
    except ImportError:
        return None
    path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    return path if path.is_file() else None


@router.get("/vendor/plotly.min.js")
def plotly_js() -> FileResponse:
    """Plotly from the installed Python package: the version pinned by pip, served offline."""
    path = _plotly_js()
    if path is None:
        raise ApiError(404, "no_plotly", "the plotly package is not installed")
    return FileResponse(path, media_type="text/javascript", headers={
        "Cache-Control": "public, max-age=86400", "X-Content-Type-Options": "nosniff"})
