"""The 3D view's doors: open a viewer, steer it, and the only way to its viser server.

A viewer (``app.viewer.Viewer``) is one viser server on 127.0.0.1 bound to one principal and
one session. The page asks for one (``POST …/viewer``), embeds ``/viser/<id>/`` as a
same-origin iframe — viser's own client page from the installed, pinned package, served here —
and the client's WebSocket comes back to ``/viser/<id>``, where this proxy checks the Origin
and the principal before it opens the upstream connection. Client messages asking viser for a
public share tunnel are dropped here and never reach viser. The page keeps plots and model in
step through the control WebSocket: it sends the cursor time, the server poses the model.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from typing import Annotated, Any

import msgspec
from fastapi import APIRouter, Depends, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from websockets.asyncio.client import connect as ws_connect

from app.access import Need, check_session
from app.audit import record
from app.auth import CurrentPrincipal, Principal, websocket_principal
from app.errors import ApiError
from app.inputs import finite_query
from app.main import AppState, state_of
from app.viewer import RecordedPoses, Viewer, ViewerLimitError, build_playback_html
from app.viser_page import viser_page

router = APIRouter(tags=["viewer"])
State = Annotated[AppState, Depends(state_of)]
log = logging.getLogger("gaitdash.viewer")

#: client → viser messages that never pass: they ask viser to open a public share tunnel
BLOCKED_CLIENT_MESSAGES = frozenset({"ShareUrlRequest", "ShareUrlDisconnect"})
#: frame budget of a standalone playback export (5 min at 25 fps); longer sessions play at a
#: lower frame rate so the file stays small enough to mail
EXPORT_MAX_FRAMES = 7500
EXPORT_FPS = 25.0


#: upstream closing handshakes in flight (kept referenced until done)
_closing: set[asyncio.Future[None]] = set()


def _viewer_out(v: Viewer) -> dict[str, Any]:
    out: dict[str, Any] = {"viewer_id": v.id, "session_id": v.session_id, "live": v.live,
                           "url": f"/viser/{v.id}/", "control": f"/api/viewers/{v.id}/control",
                           "ghost_available": v.ghost is not None}
    if v.poses is not None and len(v.poses.time_s):
        out |= {"t0": float(v.poses.time_s[0]), "t1": float(v.poses.time_s[-1])}
    return out


def _recorded(st: AppState, who: Principal, session_id: str, need: Need = "view"
              ) -> tuple[RecordedPoses, float | None]:
    from app.routers.sessions import stored_analysis

    with st.db.session() as s:
        sess = check_session(s, who, session_id, need)
        height = sess.subject.height_m if sess.subject else None
    stored = stored_analysis(st, who, session_id, need)
    if not stored.groups.get("segment_quat"):
        raise ApiError(409, "no_segments", f"session {session_id} has no segment orientations "
                       "(no common still period or no pelvis module): nothing to draw")
    return RecordedPoses.from_groups(stored.time_s, stored.groups), height


@router.post("/api/sessions/{session_id}/viewer", status_code=201)
async def open_session_viewer(session_id: str, request: Request, st: State,
                              who: CurrentPrincipal) -> dict[str, Any]:
    """A 3D viewer of one recorded session, for the asking principal only."""
    poses, height = await asyncio.to_thread(_recorded, st, who, session_id)
    viewer = await _open(st, who, lambda: Viewer(who.id, session_id, height_m=height,
                                                 poses=poses, credential_id=who.credential_id),
                         request)
    return _viewer_out(viewer)


@router.post("/api/live/viewer", status_code=201)
async def open_live_viewer(request: Request, st: State, who: CurrentPrincipal
                           ) -> dict[str, Any]:
    """A 3D viewer that follows the running live capture."""
    from app.routers.live import NOT_YOURS, may_see_live

    active = st.live is not None and st.live.active
    sid = st.live.session_id if st.live is not None and active else None
    if not who.clinical and (sid is None or sid != who.session_scope):
        raise ApiError(403, "review_only", "this review link is not for the running capture")
    if active and not await asyncio.to_thread(may_see_live, st, who, sid):  # no id, no owner
        raise ApiError(403, "forbidden", NOT_YOURS)
    if sid is None:
        raise ApiError(409, "not_running", "no recording is running: the 3D view follows "
                       "a recording")
    height = await asyncio.to_thread(_live_height, st, who, sid)
    viewer = await _open(st, who, lambda: Viewer(who.id, sid, height_m=height, live=True,
                                                 credential_id=who.credential_id), request)
    return _viewer_out(viewer)


async def _open(st: AppState, who: Principal, factory: Callable[[], Viewer],
                request: Request) -> Viewer:
    """A viewer in one of ``who``'s slots (reserved before its server starts), or 429; the
    view is audited once it exists (a refused open is no view), and closed again if the
    audit cannot be written (before any page has seen it)."""
    try:
        viewer = await asyncio.to_thread(st.viewers.open, factory, who.id)
    except ViewerLimitError as e:
        raise ApiError(429, "too_many_viewers", str(e),
                       {"limit": st.viewers.per_principal,
                        "retry_after_s": e.retry_after_s}) from e
    try:
        await asyncio.to_thread(record, st, who, "view_3d", viewer.session_id, request,
                                **({"live": True} if viewer.live else {}))
    except BaseException:
        await asyncio.to_thread(st.viewers.close, viewer.id)
        raise
    return viewer


def _live_height(st: AppState, who: Principal, session_id: str) -> float | None:
    with st.db.session() as s:
        sess = check_session(s, who, session_id, "view")
        return sess.subject.height_m if sess.subject else None


def _own_viewer(st: AppState, who: Principal, viewer_id: str) -> Viewer:
    """The viewer if it exists and belongs to ``who``: 404 if closed, 403 if another
    principal's (ids are 128-bit and bound to their principal: knowing one opens nothing)."""
    viewer = st.viewers.get(viewer_id)
    if viewer is None:
        raise ApiError(404, "no_viewer", "no such viewer (closed)")
    if viewer.principal_id != who.id:
        raise ApiError(403, "forbidden", "this 3D viewer is another principal's")
    return viewer


@router.delete("/api/viewers/{viewer_id}", status_code=204)
async def close_viewer(viewer_id: str, st: State, who: CurrentPrincipal) -> Response:
    _own_viewer(st, who, viewer_id)
    await asyncio.to_thread(st.viewers.close, viewer_id)
    return Response(status_code=204)


@router.get("/viser/{viewer_id}", include_in_schema=False)
def viser_page_redirect(viewer_id: str, st: State, who: CurrentPrincipal) -> Response:
    _own_viewer(st, who, viewer_id)
    return RedirectResponse(f"/viser/{viewer_id}/", status_code=307)


@router.get("/viser/{viewer_id}/", include_in_schema=False)
def serve_viser_page(viewer_id: str, st: State, who: CurrentPrincipal) -> Response:
    """viser's client page, from the installed package; it connects back to
    ``/viser/<id>`` (its own URL without the slash)."""
    _own_viewer(st, who, viewer_id)
    page = viser_page()
    return HTMLResponse(page.html, headers={
        "X-Frame-Options": "SAMEORIGIN", "Cache-Control": "no-store",
        "X-Content-Type-Options": "nosniff", "Content-Security-Policy": page.csp})


async def _refuse(ws: WebSocket, reason: str) -> None:
    """Refuse a WebSocket before accepting it: the handshake gets HTTP 403."""
    log.warning("websocket refused: %s", reason)
    await ws.close(code=1008, reason=reason)


def _viewer_for_socket(ws: WebSocket, viewer_id: str) -> tuple[AppState, Principal | None,
                                                                Viewer | None, str]:
    st: AppState = ws.app.state.gaitdash
    who, why = websocket_principal(ws)
    if who is None:
        return st, who, None, why
    viewer = st.viewers.get(viewer_id)
    if viewer is None or viewer.principal_id != who.id:
        return st, who, None, "no such viewer for this principal"
    return st, who, viewer, ""


@router.websocket("/viser/{viewer_id}")
async def viser_proxy(ws: WebSocket, viewer_id: str) -> None:
    """Authorised, Origin-checked pipe to the viewer's own viser server."""
    st, who, viewer, why = await asyncio.to_thread(_viewer_for_socket, ws, viewer_id)
    if viewer is None or who is None:
        await _refuse(ws, why)
        return
    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",")
               if p.strip()]
    try:
        upstream = await ws_connect(f"ws://127.0.0.1:{viewer.port}",
                                    subprotocols=offered or None,  # type: ignore[arg-type]
                                    max_size=50 * 1024 * 1024, compression=None,
                                    open_timeout=5)
    except (OSError, TimeoutError) as e:
        await _refuse(ws, f"viewer {viewer_id} is not reachable: {e}")
        return
    await ws.accept(subprotocol=upstream.subprotocol)
    st.sockets.add(who, ws)
    viewer.sockets.add(ws)
    viewer.connections += 1
    viewer.ever_connected = True
    decoder = msgspec.msgpack.Decoder()

    async def client_to_viser() -> None:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            data = msg.get("bytes")
            if data is None:
                continue  # viser speaks binary only
            try:
                kind = decoder.decode(data).get("type")
            except (msgspec.DecodeError, AttributeError):
                log.warning("viewer %s: undecodable client message dropped", viewer_id)
                continue
            if kind in BLOCKED_CLIENT_MESSAGES:
                log.warning("viewer %s: %s dropped (no public share tunnels)", viewer_id, kind)
                continue
            viewer.last_seen = time.monotonic()
            await upstream.send(data)

    async def viser_to_client() -> None:
        async for data in upstream:
            if isinstance(data, bytes):
                await ws.send_bytes(data)
            else:
                await ws.send_text(data)

    tasks = [asyncio.create_task(client_to_viser()), asyncio.create_task(viser_to_client())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        # bookkeeping first and without awaiting: a cancelled handler (server shutdown) must
        # not leave the viewer counted as watched or the socket in the registry
        viewer.connections -= 1
        viewer.last_seen = time.monotonic()
        st.sockets.remove(who, ws)
        viewer.sockets.discard(ws)
        for task in tasks:
            task.cancel()
        # the upstream closing handshake runs on its own, so cancelling this handler cannot
        # leave viser a half-open connection
        closing = asyncio.ensure_future(upstream.close())
        _closing.add(closing)
        closing.add_done_callback(_closing.discard)
        await asyncio.gather(*tasks, return_exceptions=True)
        with contextlib.suppress(RuntimeError):  # already closed by the client
            await ws.close()


@router.websocket("/api/viewers/{viewer_id}/control")
async def viewer_control(ws: WebSocket, viewer_id: str) -> None:
    """The page steers its model: ``{"t": s}`` poses it at a time (answered with the sample
    time shown), ``{"ghost"|"axes"|"trails": bool}`` toggles layers. Cursor messages that
    arrive faster than the model is posed are coalesced: only the newest is shown."""
    st, who, viewer, why = await asyncio.to_thread(_viewer_for_socket, ws, viewer_id)
    if viewer is None or who is None:
        await _refuse(ws, why)
        return
    await ws.accept()
    st.sockets.add(who, ws)
    viewer.sockets.add(ws)
    try:
        while True:
            try:
                msg = json.loads(await ws.receive_text())
                if not isinstance(msg, dict):
                    raise ValueError("not an object")
            except ValueError as e:
                await ws.send_json({"error": f"bad control message: {e}"})
                continue
            toggles = {k: bool(msg[k]) for k in ("ghost", "axes", "trails") if k in msg}
            if toggles:
                await asyncio.to_thread(viewer.set_toggles, **toggles)
            if "t" in msg:
                try:
                    t = float(msg["t"])
                    if not math.isfinite(t):
                        raise ValueError("not finite")
                except (TypeError, ValueError):
                    await ws.send_json({"error": "t must be a finite number (seconds)"})
                    continue
                shown = viewer.show_time(t)
                viewer.last_seen = time.monotonic()
                await ws.send_json({"t": shown})
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        st.sockets.remove(who, ws)
        viewer.sockets.discard(ws)


@router.get("/api/sessions/{session_id}/export/playback.html")
async def export_playback(session_id: str, request: Request, st: State, who: CurrentPrincipal,
                          t0: Annotated[float | None, finite_query()] = None,
                          t1: Annotated[float | None, finite_query()] = None) -> Response:
    """The session's 3D playback as one HTML file that plays offline (viser's scene
    serializer with its client embedded). ``t0``/``t1`` export a window."""
    poses, height = await asyncio.to_thread(_recorded, st, who, session_id, "use")
    ts = poses.time_s
    lo = float(ts[0]) if t0 is None else t0
    hi = float(ts[-1]) if t1 is None else t1
    keep = (ts >= lo) & (ts <= hi)
    if keep.sum() < 2:
        raise ApiError(422, "bad_window", f"no samples between {lo} and {hi} s")
    window = RecordedPoses(ts[keep], *({s: q[keep] for s, q in group.items()} for group in (
        poses.segment_quat, poses.sensor_quat, poses.reference_segment_quat,
        poses.trajectories)))
    span = float(window.time_s[-1] - window.time_s[0])
    fps = min(EXPORT_FPS, EXPORT_MAX_FRAMES / max(span, 1e-9))
    html = await asyncio.to_thread(build_playback_html, window, height, fps=fps,
                                   title=f"gaitdash — session {session_id}")
    await asyncio.to_thread(record, st, who, "export", session_id, request,
                            kind="playback.html", file=f"{session_id}-playback.html",
                            t0=round(lo, 3), t1=round(hi, 3))
    return HTMLResponse(html, headers={
        "Content-Disposition": f'attachment; filename="{session_id}-playback.html"'})
