"""Live capture: connect the suit (a serial port or the emulator), the pre-recording check and
guided calibration, record, mark, stop; status and the WebSocket.

Connecting is for clinicians, on an allowed port only (``app.live_ports``); the clinician who
connected owns the capture until it is disconnected, and operating it (the check — the
patient's per-module motion —, the calibration, recording, markers, stop) is theirs alone:
anyone else gets a 403 that names nothing of it. Its data (status, the WebSocket, the 3D view)
is its owner's and, while it records, also for whoever may view the session — colleagues it
is granted to, a review link to it. Each WebSocket message is checked against the connection
and session it carries, so a stream that outlives one capture never shows the next to someone
it is not for.
"""

from __future__ import annotations

import asyncio
import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request, Response, WebSocket, WebSocketDisconnect
from pydantic import Field

from app import audit
from app.access import check_session, own_subject_or_new
from app.auth import Clinician, CurrentPrincipal, Principal, websocket_principal
from app.errors import ApiError
from app.inputs import ApiIn
from app.live_ports import allowed_ports, resolve_port
from app.main import AppState, state_of
from app.models import SUBJECT_CODE_PATTERN
from app.times import iso_utc

router = APIRouter(prefix="/api/live", tags=["live"])
State = Annotated[AppState, Depends(state_of)]


class StartIn(ApiIn):
    port: str | None = None
    xbee_mode: Literal["at", "api1", "api2"] | None = None
    subject_code: str | None = Field(default=None, pattern=SUBJECT_CODE_PATTERN)


def _manager(st: AppState) -> Any:
    if st.live is None:
        raise ApiError(503, "no_live", "live capture is not available")
    return st.live


#: what anyone but a running capture's owner learns from its controls: nothing of it
NOT_YOURS = "another clinician's live capture is running: only they can operate it"
BUSY = "a live capture is running: one at a time (the suit has one radio link)"


def _owned(st: AppState, who: Principal) -> Any:
    """The live manager, if no capture runs or ``who`` started the running one; else 403
    (no session id, no owner, no data)."""
    m = _manager(st)
    if m.active and m.owner != who.id:
        raise ApiError(403, "forbidden", NOT_YOURS)
    return m


def _subject_id(st: AppState, who: Principal, code: str | None) -> str | None:
    """The principal's own subject of that code, made if new (codes are per account: another
    clinician's subject is never found by its code — issue 15, finding 3)."""
    if not code:
        return None
    with st.db.session() as s:
        return str(own_subject_or_new(s, who.id, code).id)


class ConnectIn(ApiIn):
    port: str | None = None
    xbee_mode: Literal["at", "api1", "api2"] | None = None


@router.post("/connect", status_code=201)
def connect_live(body: ConnectIn, request: Request, st: State, who: Clinician
                 ) -> dict[str, Any]:
    """Open the link to the suit for the pre-recording check, the guided calibration and the
    live view; nothing is stored until ``/record``. The connecting clinician owns the capture
    until it is disconnected (``/stop``)."""
    port = resolve_port(body.port, st.settings)  # before anything is opened
    try:
        _manager(st).connect(port, body.xbee_mode or st.settings.xbee_mode, who.id)
    except RuntimeError as e:
        raise ApiError(409, "live_busy", str(e)) from e
    except (OSError, ValueError) as e:
        raise ApiError(400, "bad_port", f"cannot connect on {port}: {e}") from e
    audit.record(st, who, "live_connect", None, request, port=port)
    return {"port": port, "connected": True}


class RecordIn(ApiIn):
    subject_code: str | None = Field(default=None, pattern=SUBJECT_CODE_PATTERN)


@router.post("/record", status_code=201)
def record_live(body: RecordIn, request: Request, st: State, who: Clinician
                ) -> dict[str, Any]:
    """Start recording on the connected suit: a new session, its journal from now on."""
    from app.live import NotConnectedError

    m = _owned(st, who)
    subject_id = _subject_id(st, who, body.subject_code)
    try:
        sid = m.record(subject_id)
    except NotConnectedError as e:
        raise ApiError(409, "not_connected", str(e)) from e
    except RuntimeError as e:
        raise ApiError(409, "live_busy", str(e)) from e
    audit.record(st, who, "live_start", sid, request, port=m.port)
    return {"session_id": sid, "port": m.port}


@router.post("/start", status_code=201)
def start_live(body: StartIn, request: Request, st: State, who: Clinician
               ) -> dict[str, Any]:
    """Connect and record in one call (an API client's form; the page connects, checks,
    calibrates, then records)."""
    m = _manager(st)
    mine = m.active and m.owner == who.id
    if m.active and (not mine or m.recording):  # before anything is stored; no details
        raise ApiError(409, "live_busy", BUSY)
    # before anything is opened or stored: an allowed port (connected: the one in use)
    port = m.port if mine and not body.port else resolve_port(body.port, st.settings)
    if mine and port != m.port:
        raise ApiError(409, "live_busy", f"connected on {m.port}, not {port}: stop first")
    try:
        subject_id = _subject_id(st, who, body.subject_code)
        sid = m.start(port, body.xbee_mode or st.settings.xbee_mode, who.id, subject_id)
    except RuntimeError as e:
        raise ApiError(409, "live_busy", str(e)) from e
    except (OSError, ValueError) as e:
        raise ApiError(400, "bad_port", f"cannot start on {port}: {e}") from e
    if not mine:
        audit.record(st, who, "live_connect", None, request, port=port)
    audit.record(st, who, "live_start", sid, request, port=port)
    return {"session_id": sid, "port": port}


@router.get("/ports")
def live_ports(st: State, who: Clinician) -> list[dict[str, Any]]:
    """The serial ports a capture may open: the suit's adapters, running emulators and the
    configured port (``configured``: the one used when none is given)."""
    return [{"device": p.device, "description": p.description, "kind": p.kind,
             "exists": p.exists, "aliases": list(p.aliases),
             "configured": p.device == st.settings.serial_port}
            for p in allowed_ports(st.settings)]


class StopIn(ApiIn):
    keep_connected: bool = Field(default=False, description="end the recording only: the "
                                 "suit stays connected for the next one")
    session_id: str | None = Field(default=None, description="stop only this recording "
                                   "(409 if it is not the one running)")


@router.post("/stop")
def stop_live(request: Request, st: State, who: Clinician, body: StopIn | None = None
              ) -> dict[str, Any]:
    """End the recording (it is stored and analysed) and disconnect the suit, or with
    ``keep_connected`` only the recording. ``session_id`` is the recording stopped, or null
    when the suit was only connected."""
    body = body or StopIn()
    m = _owned(st, who)
    port, was_connected = m.port, m.active
    try:
        sid = m.stop(disconnect=not body.keep_connected, session_id=body.session_id)
    except RuntimeError as e:
        raise ApiError(409, "not_running", str(e)) from e
    if sid is not None:
        audit.record(st, who, "live_stop", sid, request)
    if was_connected and not m.active:
        audit.record(st, who, "live_disconnect", None, request, port=port)
    return {"session_id": sid, "connected": _manager(st).active}


class MarkerIn(ApiIn):
    label: str = Field(default="marker", min_length=1, max_length=64)


@router.post("/marker", status_code=201)
def live_marker(body: MarkerIn, request: Request, st: State, who: Clinician
                ) -> dict[str, Any]:
    """Mark the current moment of the running capture (stored with the session)."""
    m = _owned(st, who)
    snap = m.snapshot
    if not m.recording:
        raise ApiError(409, "not_running", "no recording is running: nothing to mark")
    if snap.session_id != m.session_id or snap.time_s is None:
        raise ApiError(409, "no_data", "no frame has arrived yet: nothing to mark")
    event = {"t_s": round(snap.time_s, 4), "label": body.label, "by": who.id}
    with st.db.session() as s:
        sess = check_session(s, who, snap.session_id, "own")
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
        m = _owned(st, who)
        m.start_calibration(body.module)
        return dict(m.calibration_progress())
    except CalibrationBusyError as e:
        raise ApiError(409, "calibration_busy", str(e)) from e
    except RuntimeError as e:
        raise ApiError(409, "not_running", str(e)) from e


@router.get("/calibration")
def calibration_progress(st: State, who: Clinician) -> dict[str, Any]:
    """Seconds captured, fresh field samples and octants visited (all 8 and ≥ 300 samples:
    ``enough``)."""
    try:
        return dict(_owned(st, who).calibration_progress())
    except RuntimeError as e:
        raise ApiError(409, "no_calibration", str(e)) from e


@router.post("/calibration/finish")
def finish_calibration(request: Request, st: State, who: Clinician) -> dict[str, Any]:
    """Fit and store the module's calibration record (hard/soft iron, dip, gyro offset)."""
    from app.routers.modules import store_calibration

    try:
        record = _owned(st, who).finish_calibration()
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
    _owned(st, who).cancel_calibration()
    return Response(status_code=204)


@router.get("/check")
def live_check(st: State, who: Clinician) -> dict[str, Any]:
    """Pre-recording check: modules streaming, link quality, stillness and gravity."""
    try:
        return dict(_owned(st, who).check())
    except RuntimeError as e:
        raise ApiError(409, "not_running", str(e)) from e


@router.get("/status")
def live_status(st: State, who: CurrentPrincipal) -> dict[str, Any]:
    """Whether the suit is connected (``active``), whether it records, and — if ``who`` may
    see it — its newest state and whether ``who`` operates it (``mine``). A clinician sees only
    that another clinician's capture is running."""
    m = _manager(st)
    snap = m.snapshot
    if not may_see_live(st, who, snap.session_id):
        if not who.clinical:
            raise ApiError(403, "review_only", "this review link is for another session")
        return {"active": m.active, "withheld": True}
    out = {"active": m.active, **snap.to_json(), "connected": m.active,
           "recording": m.recording, "mine": m.active and m.owner == who.id}
    if out["mine"]:
        out["port"] = m.port
    return out


def may_see_live(st: AppState, who: Principal, session_id: str | None) -> bool:
    """May ``who`` see the live state that carries ``session_id``? Nothing connected: the
    idle state, clinicians. Connected: its owner; while it records, also whoever may view
    the session (grantees, a review link to it) — a link not recording is its owner's alone."""
    m = st.live
    if m is None or not m.active:
        return who.clinical and who.session_scope is None
    if who.session_scope is None and who.clinical and who.id == m.owner:
        return True
    if session_id is None or session_id != m.session_id:
        return False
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
    if not await asyncio.to_thread(may_see_live, st, who, running):
        await ws.close(code=1008, reason=NOT_YOURS)  # before accept: HTTP 403
        return
    # what this socket may see, per connection and session the stream carries (a later
    # connection may be another clinician's)
    allowed: dict[tuple[int, str | None], bool] = {}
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
            key = (snap.link_id, snap.session_id) if snap else (0, None)
            if key not in allowed:  # once per connection and session the stream carries
                allowed[key] = await asyncio.to_thread(may_see_live, st, who, key[1])
            body = snap.to_json() if snap and allowed[key] else {"withheld": True}
            await ws.send_json({"display_tick": tick, **body})
            last_tick = tick
            await ws.receive_text()  # the acknowledgement
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        st.sockets.remove(who, ws)
