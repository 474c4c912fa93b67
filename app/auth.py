"""Who is asking: every route and WebSocket depends on :func:`current_principal` (or one of
the role-narrowed forms), except the reviewed allow-list :data:`PUBLIC_ROUTES`.

A request proves itself with ``Authorization: Bearer <token>`` (API clients) or the HttpOnly,
SameSite=Strict sign-in cookie (the page). A cookie-authenticated request that changes
anything must also carry ``X-CSRF-Token`` (derived from the cookie, learnt from
``/api/auth/me``) and, if it names an ``Origin``, an allowed one: another site's form or
script can make the browser send the cookie, never the header. Open WebSockets are kept in a
registry by credential, so a revoked, expired or disabled credential can be cut at once.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, Request, WebSocket
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers

from app.credentials import CredentialInfo, csrf_token, resolve
from app.errors import ApiError
from app.origins import origin_ok

if TYPE_CHECKING:
    from collections.abc import Mapping

__all__ = ["COOKIE_NAME", "CSRF_HEADER", "PUBLIC_ROUTES", "Admin", "Clinician",
           "CurrentPrincipal", "Principal", "WebSocketRegistry", "current_principal",
           "is_public_path", "origin_allowed", "websocket_principal"]

COOKIE_NAME = "gaitdash_auth"
#: the cookie's name when it is Secure (served over https): the prefix forbids Domain and
#: requires Path=/ and Secure, so no sibling host can plant or shadow it
SECURE_COOKIE_NAME = "__Host-gaitdash_auth"
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

#: (method, path) of every route that answers without credentials — reviewed: the page and its
#: files (the sign-in form is part of it), sign-in itself, a review link's exchange, liveness.
#: ``tests/test_route_table.py`` walks the app's routes and holds every other one to 401.
PUBLIC_ROUTES: frozenset[tuple[str, str]] = frozenset({
    ("GET", "/"), ("GET", "/static/{path:path}"), ("GET", "/vendor/plotly.min.js"),
    ("GET", "/api/health"), ("POST", "/api/auth/login"), ("POST", "/api/auth/tokens"),
    ("POST", "/api/auth/review"),
})

_PUBLIC_EXACT = frozenset((m, p) for m, p in PUBLIC_ROUTES if "{" not in p)


def is_public_path(method: str, path: str) -> bool:
    """Whether a concrete request hits one of :data:`PUBLIC_ROUTES` (the gate lets only these
    through without a credential)."""
    if (method, path) in _PUBLIC_EXACT:
        return True
    return method in ("GET", "HEAD") and path.startswith("/static/")


CLINICAL_ROLES = frozenset({"clinician", "admin"})


@dataclass(frozen=True)
class Principal:
    """Who a request acts for.

    Attributes:
        id: the user's id, or ``link:<credential id>`` for a review link (an account-less
            reviewer), ``os:<name>`` for the command line.
        role: ``clinician``, ``admin`` (a clinician who also manages accounts), ``reviewer``
            or ``operator``.
        credential_id: the credential this request came with (revocation cuts by it).
        session_scope: a reviewer's one session; None for everyone else.
    """

    id: str
    role: str
    credential_id: str = ""
    username: str = ""
    session_scope: str | None = None
    expires_at: datetime | None = None

    @property
    def clinical(self) -> bool:
        return self.role in CLINICAL_ROLES

    @property
    def label(self) -> str:
        return self.username or self.id


def principal_of(info: CredentialInfo) -> Principal:
    if info.kind == "review":
        return Principal(id=f"link:{info.id}", role="reviewer", credential_id=info.id,
                         session_scope=info.session_id, expires_at=info.expires_at)
    assert info.user_id is not None
    return Principal(id=info.user_id, role=info.role, credential_id=info.id,
                     username=info.username, expires_at=info.expires_at)


def presented_token(headers: Headers, cookies: Mapping[str, str]) -> tuple[str | None, bool]:
    """The token a request presents and whether it came as the cookie. A bearer header wins:
    an API client that also holds a cookie means the header."""
    auth = headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip(), False
    token = cookies.get(SECURE_COOKIE_NAME) or cookies.get(COOKIE_NAME)
    return (token, True) if token else (None, False)


def origin_allowed(ws: WebSocket, allowed: tuple[str, ...]) -> bool:
    """Cross-site WebSocket hijacking guard: a browser always sends ``Origin`` on a WebSocket
    handshake, and a page of another site must not ride on this one's credentials. Accepted:
    no Origin (not a browser) or one of ``allowed`` (``Settings.origins``: the configured
    public origin or the bind address — never the request's own ``Host``)."""
    return origin_ok(ws.headers.get("origin"), allowed)


def request_origin_allowed(request: Request, allowed: tuple[str, ...]) -> bool:
    return origin_ok(request.headers.get("origin"), allowed)


def _state(conn: Any) -> Any:
    st = getattr(conn.app.state, "gaitdash", None)
    if st is None:
        raise ApiError(503, "starting", "the server is still starting")
    return st


UNAUTHENTICATED = "sign in first: this needs a signed-in account or a review link"
CREDENTIAL_INVALID = ("this sign-in or link has expired or was revoked: sign in again (or ask "
                      "for a new link)")


async def current_principal(request: Request) -> Principal:
    """The request's principal, or 401 (no or invalid credential) / 403 (a cookie-borne
    change without its CSRF token or from a foreign Origin).

    Async: the gate has resolved the credential already (in a thread), so this waits for
    nothing — as a sync dependency it took a request thread per request, and 200 series
    requests queued everything else behind them (``bench/series_load.py``)."""
    st = _state(request)
    token, via_cookie = presented_token(request.headers, request.cookies)
    if token is None:
        raise ApiError(401, "unauthenticated", UNAUTHENTICATED)
    stashed = getattr(request.state, "credential", None)  # resolved by app.gate already
    info = stashed[1] if stashed is not None and stashed[0] == token else \
        await run_in_threadpool(resolve, st.db, token)
    if info is None:
        raise ApiError(401, "credential_invalid", CREDENTIAL_INVALID)
    if via_cookie and request.method not in SAFE_METHODS:
        if not request_origin_allowed(request, st.settings.origins):
            raise ApiError(403, "foreign_origin", "refused: the request comes from another "
                           "site")
        if request.headers.get(CSRF_HEADER, "") != csrf_token(token):
            raise ApiError(403, "csrf", f"refused: a change made with the sign-in cookie "
                           f"needs the page's {CSRF_HEADER} header (reload the page)")
    who = principal_of(info)
    request.state.principal = who
    return who


async def require_clinician(who: Annotated[Principal, Depends(current_principal)]) -> Principal:
    if not who.clinical:
        raise ApiError(403, "review_only", "a review link shows its one session and nothing "
                       "else")
    return who


async def require_admin(who: Annotated[Principal, Depends(current_principal)]) -> Principal:
    if who.role != "admin":
        raise ApiError(403, "admin_only", "only an administrator manages accounts")
    return who


CurrentPrincipal = Annotated[Principal, Depends(current_principal)]
Clinician = Annotated[Principal, Depends(require_clinician)]
Admin = Annotated[Principal, Depends(require_admin)]


def websocket_principal(ws: WebSocket) -> tuple[Principal | None, str]:
    """A WebSocket's principal (cookie or bearer header of the handshake) after the Origin
    check, or None and why it is refused."""
    st = _state(ws)
    if not origin_allowed(ws, st.settings.origins):
        return None, f"foreign origin {ws.headers.get('origin')!r}"
    token, _ = presented_token(ws.headers, ws.cookies)
    if token is None:
        return None, "no credential"
    info = resolve(st.db, token)
    if info is None:
        return None, "credential expired or revoked"
    return principal_of(info), ""


class WebSocketRegistry:
    """Open WebSockets by credential, so they can be closed when it is revoked or expires."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._open: dict[str, set[WebSocket]] = {}
        self._principal: dict[str, str] = {}

    def add(self, principal: Principal, ws: WebSocket) -> None:
        key = principal.credential_id or principal.id
        with self._lock:
            self._open.setdefault(key, set()).add(ws)
            self._principal[key] = principal.id

    def remove(self, principal: Principal, ws: WebSocket) -> None:
        key = principal.credential_id or principal.id
        with self._lock:
            sockets = self._open.get(key, set())
            sockets.discard(ws)
            if not sockets:
                self._open.pop(key, None)
                self._principal.pop(key, None)

    def of(self, credential_id: str) -> list[WebSocket]:
        with self._lock:
            return list(self._open.get(credential_id, ()))

    def of_principal(self, principal_id: str) -> list[WebSocket]:
        with self._lock:
            return [ws for key, p in self._principal.items() if p == principal_id
                    for ws in self._open.get(key, ())]

    def credentials(self) -> set[str]:
        with self._lock:
            return set(self._open)
