"""Liveness and what the server runs on."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request

from app.auth import CurrentPrincipal
from app.main import AppState, state_of

router = APIRouter(prefix="/api", tags=["health"])
State = Annotated[AppState, Depends(state_of)]


@router.get("/health")
def health(request: Request, st: State, who: CurrentPrincipal) -> dict[str, Any]:
    backend = st.db.engine.dialect.name
    return {"status": "ok", "database": backend, "principal": who.id}
