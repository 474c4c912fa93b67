"""Liveness: public (the one answer a monitor or a starting test may read without signing in).

Anonymous callers learn only that the server is up; a signed-in clinician also reads which
database backend it runs on.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request

from app.auth import presented_token
from app.credentials import resolve
from app.main import AppState, state_of

router = APIRouter(prefix="/api", tags=["health"])
State = Annotated[AppState, Depends(state_of)]


@router.get("/health")
async def health(request: Request, st: State) -> dict[str, Any]:
    """``{"status": "ok"}`` once the server has started (503 before); with a clinician's
    credential also ``database``.

    Async, so an anonymous probe is answered on the event loop: as a sync route it queued in
    the request threads behind 200 series requests' sign-in checks (p99 166 ms on a loaded
    machine, ``bench/series_load.py``). Only a presented credential is looked up, in a thread."""
    out: dict[str, Any] = {"status": "ok"}
    token, _ = presented_token(request.headers, request.cookies)
    info = await asyncio.to_thread(resolve, st.db, token) if token else None
    if info is not None and info.kind != "review":
        out["database"] = st.db.engine.dialect.name
    return out
