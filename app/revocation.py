"""Cutting what a credential holds open: its WebSockets and its 3D viewers.

Revoking a review link or signing out cuts at once (:func:`cut`: every socket of the credential
closed together, none waiting for another's handshake); a credential that expires,
or whose account is disabled from the command line (another process), is found by
:func:`sweep`, which the server runs every ``SWEEP_EVERY_S`` seconds over the credentials that
hold something open. HTTP requests need no cutting: each one resolves its credential afresh.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Iterable
from typing import Any

from app.credentials import valid_ids

__all__ = ["CLOSE_REVOKED", "CLOSE_WAIT_S", "CLOSE_WITHDRAWN", "SWEEP_EVERY_S", "cut",
           "cut_viewers", "sweep", "sweep_forever"]

log = logging.getLogger("gaitdash.auth")

#: WebSocket close code for "your credential no longer holds" (4000–4999: the application's)
CLOSE_REVOKED = 4401
#: ... for "the sign-in holds, but this session is no longer yours to see" (a withdrawn grant)
CLOSE_WITHDRAWN = 4403
SWEEP_EVERY_S = 2.0


#: how long a cut waits for one socket's closing handshake (the close frame itself leaves
#: at once; a peer that is slow to answer it must not hold up the cut)
CLOSE_WAIT_S = 1.0


async def _close_one(ws: Any, code: int, reason: str) -> None:
    with contextlib.suppress(Exception):  # already closing or closed, or slow to answer
        await asyncio.wait_for(ws.close(code=code, reason=reason), CLOSE_WAIT_S)


async def _close_all(sockets: Iterable[Any], reason: str, code: int = CLOSE_REVOKED) -> int:
    """Close ``sockets`` all at once: a close waits for the peer's answer (a round trip, a
    busy browser's), so one after the other a page's third socket heard of a revocation only
    after the first two had been answered."""
    doomed = list(sockets)
    await asyncio.gather(*(_close_one(ws, code, reason) for ws in doomed))
    return len(doomed)


async def cut(st: Any, credential_ids: Iterable[str], reason: str = "credential revoked"
              ) -> tuple[int, int]:
    """Close the viewers and WebSockets of ``credential_ids``: (viewers, sockets) closed."""
    ids = set(credential_ids)
    if not ids:
        return 0, 0
    # sockets first: the 3D view's proxied socket then says why (4401) instead of seeing its
    # viser server vanish
    sockets = await _close_all([ws for cid in ids for ws in st.sockets.of(cid)], reason)
    viewers = await asyncio.to_thread(st.viewers.close_where,
                                      lambda v: v.credential_id in ids) if st.viewers else 0
    if viewers or sockets:
        log.info("cut %d viewers and %d websockets: %s", viewers, sockets, reason)
    return viewers, sockets


async def cut_viewers(st: Any, condition: Callable[[Any], bool], reason: str) -> int:
    """Close the viewers meeting ``condition`` (a withdrawn grant's): their pages' sockets
    first, with 4403 and ``reason`` (the page then says why instead of reconnecting), then
    the viewers."""
    if not st.viewers:
        return 0
    doomed = st.viewers.where(condition)
    said = reason.encode()[:123].decode(errors="ignore")  # a close reason holds 123 bytes
    await _close_all([ws for v in doomed for ws in list(v.sockets)], said, CLOSE_WITHDRAWN)
    return int(await asyncio.to_thread(st.viewers.close_where, condition))


async def sweep(st: Any) -> tuple[int, int]:
    """Cut whatever is held open by credentials no longer valid (expired, revoked elsewhere,
    account disabled)."""
    held = st.sockets.credentials() | (st.viewers.credentials() if st.viewers else set())
    if not held:
        return 0, 0
    still = await asyncio.to_thread(valid_ids, st.db, held)
    return await cut(st, held - still, "credential expired or revoked")


async def sweep_forever(st: Any) -> None:
    while True:
        await asyncio.sleep(SWEEP_EVERY_S)
        try:
            await sweep(st)
        except Exception:  # a database hiccup must not end the sweeping
            log.exception("credential sweep failed")
