"""Defaults that hold for every response and every file, whatever a route forgets.

* Headers: every HTTP response gets ``X-Content-Type-Options: nosniff``, ``Referrer-Policy:
  no-referrer`` (ids in URLs must not leak to other sites) and a cross-origin opener policy;
  a response that sets no policy of its own (JSON, downloads) gets ``Content-Security-Policy:
  default-src 'none'; frame-ancestors 'none'`` and ``X-Frame-Options: DENY`` — nothing of it
  runs or frames anywhere. The pages that need more set their own (``app/routers/ui.py`` for
  the app, ``app/viser_page.py`` for the 3D view).
* Files: the data directory holds health data. The server process creates files owner-only
  (umask 077) and tightens what an older version left (directories 0700, files 0600).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["SecurityHeaders", "restrict_data_dir"]

_ALWAYS = ((b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer"),
           (b"cross-origin-opener-policy", b"same-origin"))
_UNLESS_SET = ((b"content-security-policy", b"default-src 'none'; frame-ancestors 'none'"),
               (b"x-frame-options", b"DENY"))


class SecurityHeaders:
    """Pure ASGI (no response buffering, WebSockets untouched)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {k.lower() for k, _ in headers}
                headers += [(k, v) for k, v in _ALWAYS if k not in present]
                headers += [(k, v) for k, v in _UNLESS_SET if k not in present]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


def restrict_data_dir(root: Path) -> int:
    """Owner-only from now on (umask 077) and for what is already there; returns how many
    entries had to be tightened."""
    os.umask(0o077)
    tightened = 0
    for dirpath, dirnames, filenames in os.walk(root):
        for name, want in [(dirpath, 0o700)] + [(os.path.join(dirpath, f), 0o600)
                                                for f in filenames]:
            try:
                st = os.lstat(name)
            except FileNotFoundError:
                continue
            if stat.S_ISLNK(st.st_mode):
                continue
            if stat.S_IMODE(st.st_mode) & 0o077:
                os.chmod(name, stat.S_IMODE(st.st_mode) & ~0o077 | (want & 0o700))
                tightened += 1
        dirnames[:] = [d for d in dirnames if not os.path.islink(os.path.join(dirpath, d))]
    return tightened
