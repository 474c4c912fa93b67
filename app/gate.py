"""The door before the doors: an HTTP request to a private route with no valid credential is
answered 401 before a byte of its body is read, and every body but an upload's is capped.

FastAPI reads (and parses) a route's JSON body before it resolves the route's dependencies,
so without this an anonymous client could make the server swallow a 200 MB body before it
hears 401. Here the credential is resolved once (in a thread: it is a database lookup; concurrent
requests with one token share the lookup) and
left in the request's state for :func:`app.auth.current_principal`, which still decides
roles, CSRF and Origin. Every body stops at :data:`MAX_JSON_BYTES` (this API's JSON inputs are
a few kilobytes) — by the route, never by the Content-Type a client chooses: only the routes
of :data:`app.upload.UPLOAD_ROUTES` stream their body to disk under their own limit. (A cap
that multipart skipped let a stranger make the server buffer 600 MiB at the sign-in door.)
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.requests import cookie_parser
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.auth import CREDENTIAL_INVALID, UNAUTHENTICATED, is_public_path, presented_token
from app.credentials import CredentialInfo, resolve
from app.upload import is_upload_path

__all__ = ["MAX_JSON_BYTES", "CredentialGate"]

MAX_JSON_BYTES = 1024 * 1024
STATE_KEY = "credential"
TOO_LARGE = f"a request body other than an upload is at most {MAX_JSON_BYTES // 1024} KiB"


async def _error(send: Send, status: int, code: str, message: str) -> None:
    body = json.dumps({"error": {"code": code, "message": message, "detail": None}}).encode()
    await send({"type": "http.response.start", "status": status, "headers": [
        (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def _without_body(send: Send) -> Send:
    """``send`` with every response body emptied (a HEAD's answer: the GET's head only)."""
    async def sender(message: Message) -> None:
        if message["type"] == "http.response.body":
            message = {**message, "body": b""}
        await send(message)
    return sender


class CredentialGate:
    """Pure ASGI; WebSockets pass (their handlers check the handshake before accepting).

    A HEAD request is answered as its GET without the body (RFC 9110), by every route: the
    routes themselves take only GET (``HEAD /`` once answered 401)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        #: credentials being resolved now, by token: a burst with one token (a page's plots,
        #: 200 series requests) shares one lookup instead of taking every request thread —
        #: whose interpreter lock then delayed even the event loop's own answers
        self._resolving: dict[str, asyncio.Future[CredentialInfo | None]] = {}

    async def _resolve(self, db: Any, token: str) -> CredentialInfo | None:
        """:func:`app.credentials.resolve`, one lookup per token at a time (a request that
        arrives while one runs takes its answer: at most that lookup's age, milliseconds)."""
        running = self._resolving.get(token)
        if running is None:
            running = asyncio.ensure_future(run_in_threadpool(resolve, db, token))
            self._resolving[token] = running
            running.add_done_callback(lambda _f: self._resolving.pop(token, None))
        return await asyncio.shield(running)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if scope["method"] == "HEAD":
            scope, send = {**scope, "method": "GET"}, _without_body(send)
        headers = Headers(scope=scope)
        if not is_public_path(scope["method"], scope["path"]):
            st = getattr(scope["app"].state, "gaitdash", None) if "app" in scope else None
            token, _ = presented_token(headers, cookie_parser(headers.get("cookie", "")))
            if token is None:
                await _error(send, 401, "unauthenticated", UNAUTHENTICATED)
                return
            if st is not None:
                info = await self._resolve(st.db, token)
                if info is None:
                    await _error(send, 401, "credential_invalid", CREDENTIAL_INVALID)
                    return
                scope.setdefault("state", {})[STATE_KEY] = (token, info)
        if is_upload_path(scope["method"], scope["path"]):  # streamed under its own limit
            await self.app(scope, receive, send)
            return
        length = headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > MAX_JSON_BYTES:
            await _error(send, 413, "body_too_large", TOO_LARGE)
            return
        received = 0
        refused = False

        async def counted() -> Message:
            nonlocal received, refused
            message = await receive()
            if message["type"] == "http.request" and not refused:
                received += len(message.get("body", b""))
                if received > MAX_JSON_BYTES:  # a chunked body without Content-Length
                    refused = True
                    await _error(send, 413, "body_too_large", TOO_LARGE)
                    return {"type": "http.disconnect"}
            return message

        async def unless_refused(message: Message) -> None:
            if not refused:  # the 413 has been sent: the app's answer goes nowhere
                await send(message)

        await self.app(scope, counted, unless_refused)

