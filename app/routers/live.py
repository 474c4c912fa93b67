"""Live capture: start/stop from a serial port or the emulator, status, and the WebSocket.

Operating the suit (start, calibration, the pre-recording check) is for clinicians; a running
capture's data (status, the WebSocket, its 3D view) is for whoever may view its session — its
owner, colleagues it is granted to, a review link to it; stopping and marking for its owner.
Each WebSocket message is checked against the session it carries, so a stream that outlives
one capture never shows the next to someone it is not for.
"""

from __future__ import annotations

import asyncio
import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response, WebSocket, WebSocketDisconnect
from pydantic import Field

from app import audit
from app.access import check_session, own_subject_or_new
from app.auth import Clinician, CurrentPrincipal, Principal, websocket_principal
from app.errors import ApiError
from app.inputs import ApiIn
from app.main import AppState, state_of
from app.models import SUBJECT_CODE_PATTERN
from app.times import iso_utc

router = APIRouter(prefix="/api/live", tags=["live"])
State = Annotated[AppState, Depends(state_of)]


class StartIn(ApiIn):
    port: str | None = None
    xbee_mode: str | None = None
    subject_code: str | None = Field(default=None, pattern=SUBJECT_CODE_PATTERN)


def _manager(st: AppState) -> Any:
    if st.live is None:
        raise ApiError(503, "no_live", "live capture is not available")
    return st.live


@router.post("/start", status_code=201)
def start_live(body: StartIn, request: Request, st: State, who: Clinician
               ) -> dict[str, Any]:
    port = body.port or st.settings.serial_port
    if not port:
        raise ApiError(400, "no_port", "no serial port: give one, or start the server with "
                       "--serial-port or --emulator")
    subject_id = None
    if body.subject_code:
        with st.db.session() as s:
            subject_id = own_subject_or_new(s, who.id, body.subject_code).id
    try:
        sid = _manager(st).start(port, body.xbee_mode or st.settings.xbee_mode, who.id,
                                 subject_id)
    except RuntimeError as e:
        raise ApiError(409, "live_busy", str(e)) from e
    except (OSError, ValueError) as e:
        raise ApiError(400, "bad_port", f"cannot start on {port}: {e}") from e
    audit.record(st, who, "live_start", sid, request, port=port)
    return {"session_id": sid, "port": port}


@router.post("/stop")
def stop_live(request: Request, st: State, who: Clinician) -> dict[str, Any]:
    running = _manager(st).session_id if _manager(st).active else None
    if running is not None:
        with st.db.session() as s:
            check_session(s, who, running, "own")
    try:
        sid = _manager(st).stop()
    except RuntimeError as e:
        raise ApiError(409, "not_running", str(e)) from e
    audit.record(st, who, "live_stop", sid, request)
    return {"session_id": sid}


class MarkerIn(ApiIn):
    label: str = Field(default="marker", min_length=1, max_length=64)


@router.post("/marker", status_code=201)
def live_marker(body: MarkerIn, request: Request, st: State, who: Clinician
                ) -> dict[str, Any]:
    """Mark the current moment of the running capture (stored with the session)."""
    snap = _manager(st).snapshot
    if not _manager(st).active or snap.session_id is None:
        raise ApiError(409, "not_running", "no live capture is running")
    if snap.time_s is None:
        raise ApiError(409, "no_data", "no frame has arrived yet: nothing to mark")
    event = {"t_s": round(snap.time_s, 4), "label": body.label, "by": who.id}
    with st.db.session() as s:
        sess = check_session(s, who, snap.session_id, "use")
        sess.events = [*(sess.events or []), event]
    audit.record(st, who, "marker", snap.session_id, request, t_s=event["t_s"], live=True)
    return event


class CalibrationIn(ApiIn):
    module: str = Field(pattern="^M[1-7]$", description="the module to turn: M1 … M7")


@router.post("/calibration", status_code=201)
def start_calibration(body: CalibrationIn, st: State, who: Clinician
                      ) -> dict[str, Any]:
    """Start a guided figure-eight of one module: turn it through every direction, starting
    and ending still, while the others rest; poll the progress, then finish."""
    from app.live import CalibrationBusyError

    try:
        _manager(st).start_calibration(body.module)
        return dict(_manager(st).calibration_progress())
    except CalibrationBusyError as e:
        raise ApiError(409, "calibration_busy", str(e)) from e
    except RuntimeError as e:
        raise ApiError(409, "not_running", str(e)) from e


@router.get("/calibration")
def calibration_progress(st: State, who: Clinician) -> dict[str, Any]:
    """Seconds captured, fresh field samples and octants visited (all 8 and ≥ 300 samples:
    ``enough``)."""
    try:
        return dict(_manager(st).calibration_progress())
    except RuntimeError as e:
        raise ApiError(409, "no_calibration", str(e)) from e


@router.post("/calibration/finish")
def finish_calibration(request: Request, st: State, who: Clinician) -> dict[str, Any]:
    """Fit and store the module's calibration record (hard/soft iron, dip, gyro offset)."""
    from app.routers.modules import store_calibration

    try:
        record = _manager(st).finish_calibration()
    except RuntimeError as e:
        raise ApiError(409, "no_calibration", str(e)) from e
    except ValueError as e:
        raise ApiError(422, "calibration_failed", f"the figure-eight could not be fitted: {e}"
                       " — turn the module through more directions and try again") from e
    stored = store_calibration(st, record)
    audit.record(st, who, "calibrate", None, request, module=record.module,
                 source="figure-eight")
    at = stored.calibrated_at
    return {"module": record.module, "residual": record.residual,
            "coverage": record.coverage, "calibrated_at": None if at is None else iso_utc(at)}


@router.delete("/calibration", status_code=204)
def cancel_calibration(st: State, who: Clinician) -> Response:
    _manager(st).cancel_calibration()
    return Response(status_code=204)


@router.get("/check")
def live_check(st: State, who: Clinician) -> dict[str, Any]:
    """Pre-recording check: modules streaming, link quality, stillness and gravity."""
    try:
        return dict(_manager(st).check())
    except RuntimeError as e:
        raise ApiError(409, "not_running", str(e)) from e


@router.get("/status")
def live_status(st: State, who: CurrentPrincipal) -> dict[str, Any]:
    """Whether a capture runs and, if ``who`` may view it, its newest state (a clinician
    sees only that another clinician's capture is running)."""
    m = _manager(st)
    snap = m.snapshot
    if not may_see_live(st, who, snap.session_id):
        if not who.clinical:
            raise ApiError(403, "review_only", "this review link is for another session")
        return {"active": m.active, "withheld": True}
    return {"active": m.active, **snap.to_json()}


def may_see_live(st: AppState, who: Principal, session_id: str | None) -> bool:
    """May ``who`` see the live state of ``session_id`` (None: the link streams with no
    capture, which only clinicians see)?"""
    if session_id is None:
        return who.clinical
    try:
        with st.db.session() as s:
            check_session(s, who, session_id, "view")
    except ApiError:
        return False
    return True


@router.websocket("/ws")
async def live_ws(ws: WebSocket, display_hz: Annotated[float, Query(gt=0, le=60)] = 20.0
                  ) -> None:
    """The newest state once per display tick, one message in flight per client.

    After each message the client acknowledges (any text frame). Only then is the next
    display tick's *newest* state sent: a client that keeps up sees every ``display_tick``;
    a slow one skips ticks and never works through a backlog (which TCP buffers would
    otherwise hold). Ingestion never waits for any client.
    """
    st: AppState = ws.app.state.gaitdash
    who, why = await asyncio.to_thread(websocket_principal, ws)
    if who is None:
        await ws.close(code=1008, reason=why)  # before accept: HTTP 403
        return
    running = st.live.session_id if st.live is not None and st.live.active else None
    if who.session_scope is not None and who.session_scope != running:
        await ws.close(code=1008, reason="this review link is not for the running capture")
        return
    allowed: dict[str | None, bool] = {}
    await ws.accept()
    st.sockets.add(who, ws)
    period = 1.0 / display_hz
    origin = time.monotonic()
    last_tick = -1
    try:
        while True:
            tick = int((time.monotonic() - origin) / period)
            if tick == last_tick:  # wait for the next display tick
                await asyncio.sleep(origin + (tick + 1) * period - time.monotonic())
                continue
            snap = st.live.snapshot if st.live is not None else None
            sid = snap.session_id if snap else None
            if sid not in allowed:  # once per session the stream carries
                allowed[sid] = await asyncio.to_thread(may_see_live, st, who, sid)
            body = snap.to_json() if snap and allowed[sid] else {"withheld": True}
            await ws.send_json({"display_tick": tick, **body})
            last_tick = tick
            await ws.receive_text()  # the acknowledgement
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        st.sockets.remove(who, ws)
