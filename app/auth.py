"""Who is asking: every route and WebSocket depends on :func:`current_principal`.

Until the accounts issue this is the single local clinician; open WebSockets are kept in a
registry so that a revoked credential can cut them later.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, WebSocket

__all__ = ["CurrentPrincipal", "Principal", "WebSocketRegistry", "current_principal"]


@dataclass(frozen=True)
class Principal:
    id: str
    role: str


LOCAL_CLINICIAN = Principal(id="local-clinician", role="clinician")


def current_principal() -> Principal:
    return LOCAL_CLINICIAN


CurrentPrincipal = Annotated[Principal, Depends(current_principal)]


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
