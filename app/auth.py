"""Who is asking: every route and WebSocket depends on :func:`current_principal`.

Until the accounts issue this is the single local clinician; open WebSockets are kept in a
registry so that a revoked credential can cut them later.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, WebSocket

__all__ = ["CurrentPrincipal", "Principal", "WebSocketRegistry", "current_principal",
           "origin_allowed"]


@dataclass(frozen=True)
class Principal:
    id: str
    role: str


LOCAL_CLINICIAN = Principal(id="local-clinician", role="clinician")


def current_principal() -> Principal:
    return LOCAL_CLINICIAN


CurrentPrincipal = Annotated[Principal, Depends(current_principal)]


def origin_allowed(ws: WebSocket, public_origin: str = "") -> bool:
    """Cross-site WebSocket hijacking guard: a browser always sends ``Origin`` on a WebSocket
    handshake, and a page of another site must not ride on this one's credentials. Accepted:
    no Origin (not a browser), the configured public origin, or the origin the request itself
    names (scheme + ``Host``)."""
    origin = ws.headers.get("origin")
    if origin is None:
        return True
    if public_origin:
        return origin == public_origin
    host = ws.headers.get("host", "")
    scheme = "https" if ws.url.scheme == "wss" else "http"
    return bool(host) and origin == f"{scheme}://{host}"


class WebSocketRegistry:
    """Open WebSockets per principal, so they can be closed when a credential is revoked."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._open: dict[str, set[WebSocket]] = {}

    def add(self, principal: Principal, ws: WebSocket) -> None:
        with self._lock:
            self._open.setdefault(principal.id, set()).add(ws)

    def remove(self, principal: Principal, ws: WebSocket) -> None:
        with self._lock:
            self._open.get(principal.id, set()).discard(ws)

    def of(self, principal_id: str) -> list[WebSocket]:
        with self._lock:
            return list(self._open.get(principal_id, ()))
