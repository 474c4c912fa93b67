"""Sessions: upload, list and search, detail with job progress, series, agreement, exports."""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import FileResponse, PlainTextResponse, Response
from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.orm import object_session

from app.access import Need, check_session, visible_sessions
from app.analysis_store import StoredAnalysis
from app.audit import VIEW_COALESCE_S, record
from app.auth import Clinician, CurrentPrincipal, Principal
from app.credentials import revoke_where
from app.errors import ApiError, ErrorBody
from app.importers import ImportFormatError, MappingError
from app.importers.xsens_format import check_mapping
from app.ingest import (
    RAW_SET_NAME,
    import_error_detail,
    run_import,
    store_recording,
    store_session,
)
from app.inputs import ApiIn, finite_query
from app.main import AppState, state_of
from app.models import Analysis, Artifact, Job, Session, Subject, User, check_subject_code
from app.revocation import cut
from app.series_service import SeriesBusyError
from app.times import UtcTime, naive_utc
from app.upload import display_name, read_multipart
from fusion.physiology import PHYSIOLOGICAL_RANGE_DEG

router = APIRouter(prefix="/api/sessions", tags=["sessions"])
State = Annotated[AppState, Depends(state_of)]
ERRORS: dict[int | str, dict[str, Any]] = {
    c: {"model": ErrorBody} for c in (400, 404, 409, 413, 415, 422, 429)}

UPLOAD_SCHEMA = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object",
            "required": ["file"],
            "properties": {
                "file": {"type": "array", "items": {"type": "string", "format": "binary"},
                         "description": "one recording file (raw capture, device recording, "
                                        "CSV, session export), or several Xsens .txt files"},
                "format": {"type": "string",
                           "enum": ["auto", "capture", "csv", "xsens", "session"]},
                "xbee_mode": {"type": "string", "enum": ["at", "api1", "api2"]},
                "subject_code": {"type": "string"},
                "mapping": {"type": "string", "description": "JSON object, Xsens device id → "
                            "segment (pelvis, left_thigh, …), module id (M1…M7), OpenSim name "
                            "(pelvis_imu, …) or \"ignore\" (leave that sensor's files out); "
                            "overrides a myIMUMappings.xml's entries. Two sensors on one "
                            "segment: 400 bad_mapping, nothing stored"},
                "notes": {"type": "string"},
            }}}},
    }
}


class JobOut(BaseModel):
    state: str
    stage: str
    progress: float
    error: str | None


class SessionOut(BaseModel):
    id: str
    state: str
    owner: str
    owner_name: str | None = Field(default=None, description="the owner's user name (not "
                                   "shown to review links)")
    subject_code: str | None
    recorded_at: UtcTime
    protocol: str
    source_format: str
    source_filename: str
    notes: str
    error: str | None
    job: JobOut | None
    quality: dict[str, Any] | None = None
    notes_analysis: list[Any] | None = None
    import_report: dict[str, Any] | None = None
    calibrated_modules: list[str] | None = None
    timeline: dict[str, Any] | None = None
    withheld: dict[str, str] | None = Field(default=None, description="what the analysis "
                                            "could not compute and why, e.g. {\"joint_angles\":"
                                            " \"no pelvis module: …\"}; {} when nothing was")
    reference: dict[str, Any] | None = Field(default=None, description="the recording's "
                                             "reference: {\"name\": \"Xsens\", "
                                             "\"has_magnetometer\": true}; null: none")
    remappable: bool | None = Field(default=None, description="an Xsens session whose "
                                    "upload was kept: PUT …/mapping re-imports it")
    range_flags: dict[str, Any] | None = Field(default=None, description="per joint-angle "
                                               "method (joint_angles, constraint_knee_flexion,"
                                               " constraint_knee_angles), joint and angle: "
                                               "{low_deg, high_deg, outside_share, worst_deg}"
                                               " against the physiological range; null: an "
                                               "analysis stored before them")
    physiological_range_deg: dict[str, dict[str, tuple[float, float]]] | None = Field(
        default=None, description="the limits the page checks every joint angle against: "
        "joint kind (hip, knee, ankle) → angle → [low, high] deg (fusion.physiology)")


class MarkerIn(ApiIn):
    t_s: float = Field(ge=0, description="seconds from the start of the recording")
    label: str = Field(default="marker", min_length=1, max_length=64)


def _latest_job(sess: Session) -> Job | None:
    return max(sess.jobs, key=lambda j: j.created_at, default=None)


def _owner_name(sess: Session) -> str | None:
    owner = object_session(sess).get(User, sess.owner)  # type: ignore[union-attr]
    return owner.username if owner is not None else None


def _out(sess: Session, *, detail: bool = False, names: bool = True,
         withheld: dict[str, dict[str, str] | None] | None = None) -> SessionOut:
    """``withheld``: the list's analyses' withheld results by session id, read in one query
    (the analysis rows themselves are large)."""
    job = _latest_job(sess)
    return SessionOut(
        id=sess.id, state=sess.state, owner=sess.owner,
        owner_name=_owner_name(sess) if names else None,
        subject_code=sess.subject.code if sess.subject else None,
        recorded_at=sess.recorded_at, protocol=sess.protocol,
        source_format=sess.source_format,
        source_filename=display_name(sess.source_filename or "", fallback=""),
        notes=sess.notes, error=sess.error,
        job=JobOut(state=job.state, stage=job.stage, progress=job.progress, error=job.error)
        if job else None,
        quality=sess.analysis.quality if detail and sess.analysis else None,
        notes_analysis=sess.analysis.notes if detail and sess.analysis else None,
        import_report={k: v for k, v in (sess.import_report or {}).items() if k != "strides"}
        if detail else None,
        calibrated_modules=sorted(sess.calibration_used or {}) if detail else None,
        withheld=(withheld.get(sess.id) if withheld is not None
                  else dict(sess.analysis.withheld or {}) if sess.analysis else None),
        reference=_reference(sess.analysis) if detail and sess.analysis else None,
        remappable=sess.source_format == "xsens" and any(
            a.kind == "upload" for a in sess.artifacts) if detail else None,
        range_flags=sess.analysis.range_flags if detail and sess.analysis else None,
        physiological_range_deg=PHYSIOLOGICAL_RANGE_DEG if detail else None,
    )


def _reference(a: Any) -> dict[str, Any] | None:
    """The analysis' reference; one stored before references were named, that has
    agreement figures, had one whose name was not kept (``name`` null)."""
    if a.reference is not None:
        return dict(a.reference)
    had = bool((a.agreement or {}).get("segments"))
    return {"name": None, "has_magnetometer": None} if had else None


def upload_slot(st: State, who: Clinician) -> Iterator[None]:
    """One of the principal's upload slots for the request (429 before the body is read)."""
    with st.upload_limiter.slot(who.id):
        yield


UploadSlot = Annotated[None, Depends(upload_slot)]


@router.post("", status_code=202, openapi_extra=UPLOAD_SCHEMA, responses=ERRORS)
async def upload_session(request: Request, st: State, who: Clinician,
                         _slot: UploadSlot) -> SessionOut:
    """Upload a recording; the analysis runs in the background (poll the session's job)."""
    form = await read_multipart(request, st.store, st.settings.max_upload_bytes)
    try:
        if not form.files:
            raise ApiError(400, "no_file", "the upload has no file part")
        subject_code = form.fields.get("subject_code") or None
        if subject_code is not None:
            try:
                check_subject_code(subject_code)
            except ValueError as e:
                raise ApiError(422, "bad_subject_code", str(e)) from e
        fmt = form.fields.get("format", "auto")
        options = {"xbee_mode": form.fields.get("xbee_mode")} if form.fields.get("xbee_mode") \
            else {}
        mapping = _mapping(form.fields.get("mapping"))
        # parsing is Python-heavy: a separate process keeps the GIL free for the live link
        result = await asyncio.get_running_loop().run_in_executor(
            st.import_pool, run_import, [str(f.path) for f in form.files],
            [f.filename for f in form.files], fmt, options, mapping)
        single = len(form.files) == 1
        session_id = await asyncio.to_thread(
            store_session, st, result.recording, owner=who.id, source_format=result.format,
            source_filename=", ".join(f.filename for f in form.files),
            subject_code=subject_code,
            notes=form.fields.get("notes", ""), report=result.report,
            raw_upload=form.files[0].path if single else None,
            raw_files=None if single else [(f.path, f.filename) for f in form.files])
        if result.format == "xsens":
            await asyncio.to_thread(remember_placements, st, who.id, result.report)
    except MappingError as e:
        raise ApiError(400, "bad_mapping", f"mapping: {e.reason}",
                       import_error_detail(e)) from e
    except ImportFormatError as e:
        raise ApiError(422, "bad_file", str(e), import_error_detail(e)) from e
    finally:
        form.discard()
    # after the fact (the id exists only now); no file names: they may name the patient
    await asyncio.to_thread(record, st, who, "upload", session_id, request,
                            format=result.format, files=len(form.files))
    with st.db.session() as s:
        sess = s.get(Session, session_id)
        assert sess is not None
        return _out(sess)


def _mapping(text: str | None) -> dict[str, str] | None:
    if not text:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ApiError(400, "bad_mapping", f"mapping is not JSON: {e}") from e
    if not isinstance(value, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                              for k, v in value.items()):
        raise ApiError(400, "bad_mapping", "mapping must be a JSON object of strings")
    return checked_mapping(value)


def checked_mapping(value: dict[str, str]) -> dict[str, str]:
    """``value`` if it is a mapping the importer accepts (known targets, one sensor per
    segment), else 400 ``bad_mapping`` — before any file is read or anything stored."""
    try:
        check_mapping(value, label="mapping")
    except MappingError as e:
        raise ApiError(400, "bad_mapping", f"mapping: {e.reason}") from e
    return value


def remember_placements(st: AppState, owner: str, report: dict[str, Any]) -> None:
    """The account's placements after an Xsens import: every device with a file."""
    from app.placements import remember

    applied = report.get("mapping") or {}
    remember(st.db, owner, {dev: None if seg == "ignore" else seg
                            for dev, seg in applied.items()})


@router.get("/csv-template", responses=ERRORS, response_class=PlainTextResponse)
def get_csv_template(who: Clinician) -> PlainTextResponse:
    """A CSV with the documented columns (all seven modules, DMP reference), ready to fill."""
    from app.importers.csv_format import csv_template

    return PlainTextResponse(csv_template(), media_type="text/csv", headers={
        "Content-Disposition": 'attachment; filename="gaitdash-template.csv"'})


@router.get("", responses=ERRORS)
def list_sessions(st: State, who: Clinician,
                  subject: Annotated[str | None, Query(description="subject code")] = None,
                  state: Annotated[str | None, Query()] = None,
                  q: Annotated[str | None, Query(description="file name or notes contain")]
                  = None,
                  since: Annotated[datetime | None, Query(description="recorded at or after")]
                  = None,
                  until: Annotated[datetime | None, Query(description="recorded before")]
                  = None) -> list[SessionOut]:
    """Your sessions and those shared with you, newest first."""
    with st.db.session() as s:
        stmt = select(Session).where(visible_sessions(who)).order_by(Session.created_at.desc())
        if subject:
            stmt = stmt.join(Subject).where(Subject.code == subject)
        if state:
            stmt = stmt.where(Session.state == state)
        if q:
            stmt = stmt.where(Session.source_filename.contains(q) | Session.notes.contains(q))
        if since:
            stmt = stmt.where(Session.recorded_at >= naive_utc(since))
        if until:
            stmt = stmt.where(Session.recorded_at < naive_utc(until))
        found = list(s.scalars(stmt))
        withheld: dict[str, dict[str, str] | None] = {
            sid: dict(w or {}) for sid, w in s.execute(
                select(Analysis.session_id, Analysis.withheld).where(
                    Analysis.session_id.in_([x.id for x in found])))} if found else {}
        return [_out(x, withheld=withheld) for x in found]




@router.post("/{session_id}/attach", status_code=202, openapi_extra=UPLOAD_SCHEMA,
             responses=ERRORS)
async def attach_full_rate(session_id: str, request: Request, st: State,
                           who: Clinician, _slot: UploadSlot) -> SessionOut:
    """Attach the device's own full-rate (200 Hz RAW) recording to the live session it
    belongs to: same device id, overlapping device time. It replaces the live-rate recording
    for the analysis; the live journal stays."""
    with st.db.session() as s:
        sess = check_session(s, who, session_id, "own")
        if sess.source_format != "live":
            raise ApiError(409, "not_live", "only a live session takes a full-rate recording")
        live_cfg = dict(sess.device_config or {})
        zero = (sess.import_report or {}).get("device_time_zero_s")  # the session's clock
    form = await read_multipart(request, st.store, st.settings.max_upload_bytes)
    try:
        if len(form.files) != 1:
            raise ApiError(400, "one_file", "attach exactly one device recording")
        f = form.files[0]
        result = await asyncio.get_running_loop().run_in_executor(
            st.import_pool, run_import, [str(f.path)], [f.filename], "capture", {}, None)
        cfg = result.recording.metadata.get("device_config") or {}
        if cfg.get("stream_type") != 3:
            raise ApiError(422, "not_full_rate", f"{f.filename} is not a full-rate (RAW) "
                           "device recording")
        if live_cfg and cfg.get("device_id") != live_cfg.get("device_id"):
            raise ApiError(422, "other_device", f"{f.filename} comes from device "
                           f"{cfg.get('device_id')}, the session from {live_cfg.get('device_id')}")
        recording = result.recording
        if isinstance(zero, int | float):  # on the live session's clock, as its markers are
            from app.live import on_session_clock

            recording = on_session_clock(recording, float(zero))
        store_recording(st, session_id, recording,
                        source="device full-rate recording",
                        name="recording-fullrate.gaitdash.zip")
        raw = st.store.put_file(session_id, "device-fullrate" + (Path(f.filename).suffix
                                                                 or ".bin"), f.path)
        with st.db.session() as s:
            s.add(Artifact(session_id=session_id, kind="fullrate", relpath=raw.relpath,
                           sha256=raw.sha256, size_bytes=raw.size_bytes))
    except ImportFormatError as e:
        raise ApiError(422, "bad_file", str(e), import_error_detail(e)) from e
    finally:
        form.discard()
    await asyncio.to_thread(record, st, who, "upload", session_id, request, kind="fullrate")
    st.jobs.submit(session_id)
    with st.db.session() as s:
        return _out(check_session(s, who, session_id, "own"))


@router.get("/{session_id}", responses=ERRORS)
def get_session(session_id: str, request: Request, st: State, who: CurrentPrincipal
                ) -> SessionOut:
    """The session's detail: opening it is a ``view`` in the audit log (repeats within a
    minute, as the page's progress polling makes them, are one view)."""
    with st.db.session() as s:
        sess = check_session(s, who, session_id, "view")
        out = _out(sess, detail=True, names=who.clinical)
        events = list(sess.events or [])
        ready = sess.analysis is not None
    if ready:
        stored = stored_analysis(st, who, session_id)
        t = stored.time_s
        out.timeline = {"t0": float(t[0]) if t.size else 0.0,
                        "t1": float(t[-1]) if t.size else 0.0,
                        "still_periods": stored.still_periods_s.round(3).tolist(),
                        "gaps": stored.gap_spans_s.round(3).tolist(),
                        "events": markers_out(events)}
    record(st, who, "view", session_id, request, coalesce_s=VIEW_COALESCE_S)
    return out


def marker_digest(event: dict[str, Any]) -> str:
    """A marker's id: the digest of what it says (markers never change; two identical ones
    share an id, and a delete removes one of them). Markers stored before ids, live ones
    too, have one as well."""
    key = json.dumps([event.get("t_s"), event.get("label"), event.get("by")], default=str)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def _finite_time(event: dict[str, Any]) -> float | None:
    t = event.get("t_s")
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        return None
    return float(t)


def _marker_order(event: dict[str, Any]) -> float:
    """Markers in time order, those without a finite time last."""
    t = _finite_time(event)
    return math.inf if t is None else t


def markers_out(events: list[Any] | None) -> list[dict[str, Any]]:
    """The markers as answered: each with its id; a time that is no finite number (an older
    server stored ``t_s: 1e999``) as null, so the page can list the marker and delete it."""
    return [{**e, "t_s": _finite_time(e), "id": marker_digest(e)}
            for e in events or [] if isinstance(e, dict)]


@router.post("/{session_id}/markers", status_code=201, responses=ERRORS)
def add_marker(session_id: str, body: MarkerIn, request: Request, st: State,
               who: CurrentPrincipal) -> dict[str, Any]:
    """An event marker at a time of the recording (heel strike seen on video, a stumble)."""
    with st.db.session() as s:
        sess = check_session(s, who, session_id, "use")
        events = sorted([*(sess.events or []), {"t_s": round(body.t_s, 4),
                                                "label": body.label, "by": who.id}],
                        key=_marker_order)
        sess.events = events  # a new list: JSON columns track assignment, not mutation
    record(st, who, "marker", session_id, request, t_s=round(body.t_s, 4))  # label: free text
    return {"events": markers_out(events)}


@router.delete("/{session_id}/markers/{marker_id}", responses=ERRORS)
def delete_marker(session_id: str, marker_id: str, request: Request, st: State,
                  who: CurrentPrincipal) -> dict[str, Any]:
    """Delete an event marker by its id (whoever may add markers to the session may delete
    them); the remaining markers."""
    with st.db.session() as s:
        sess = check_session(s, who, session_id, "use")
        events = list(sess.events or [])
        at = next((k for k, e in enumerate(events)
                   if isinstance(e, dict) and marker_digest(e) == marker_id), None)
        if at is None:
            raise ApiError(404, "not_found", f"no marker {marker_id} in session {session_id}")
        removed = events.pop(at)
        sess.events = events
    record(st, who, "marker", session_id, request, deleted=True,
           t_s=_finite_time(removed))
    return {"events": markers_out(events)}


@router.delete("/{session_id}", status_code=204, responses=ERRORS)
async def delete_session(session_id: str, request: Request, st: State, who: CurrentPrincipal
                         ) -> Response:
    """Delete a session (its owner only); its review links are revoked and cut."""
    await asyncio.to_thread(_delete_session, st, who, session_id, request)
    await cut(st, revoke_where(st.db, session_id=session_id), "session deleted")
    return Response(status_code=204)


def _delete_session(st: AppState, who: Principal, session_id: str, request: Request) -> None:
    with st.db.session() as s:
        check_session(s, who, session_id, "own")  # a 403/404 is no deletion
    record(st, who, "delete", session_id, request)  # before: no deletion without its event
    with st.db.session() as s:
        sess = s.get(Session, session_id)
        if sess is not None:
            s.delete(sess)
    st.store.delete_session(session_id)


def _artifact_ref(st: AppState, who: Principal, session_id: str, kind: str,
                  need: Need = "view") -> tuple[str, str]:
    with st.db.session() as s:
        sess = check_session(s, who, session_id, need)
        art = next((a for a in sess.artifacts if a.kind == kind), None)
        if art is None:
            raise ApiError(409, "not_ready", f"session {session_id} has no {kind} yet "
                           f"(state {sess.state})")
        return str(st.store.path(art.relpath)), art.sha256


def stored_analysis(st: AppState, who: Principal, session_id: str, need: Need = "view"
                    ) -> StoredAnalysis:
    """A session's stored analysis arrays (read member by member, kept within the byte
    budget: ``app.series_service``) if ``who`` may ``need`` them; 409 while it has none. The
    3D viewer reads its poses through this too."""
    return st.series.stored(*_artifact_ref(st, who, session_id, "analysis", need))


SeriesKind = Literal["orientation", "segments", "euler", "joints", "trajectory",
                     "reference_euler", "reference_joints", "reference_segments",
                     "constraint_knees", "hinge_knees"]


@router.get("/{session_id}/series", responses={**ERRORS, 503: {"model": ErrorBody}},
            response_class=Response)
async def get_series(session_id: str, st: State, who: CurrentPrincipal,
                     kind: SeriesKind = "joints",
                     max_points: Annotated[int, Query(ge=10, le=200_000)] = 2000,
                     t0: Annotated[float | None,
                                   finite_query(description="zoom window start, s")] = None,
                     t1: Annotated[float | None,
                                   finite_query(description="zoom window end, s")] = None
                     ) -> Response:
    """Time series, decimated to ``max_points`` per series with each bucket's min and max;
    with ``t0``/``t1`` only that window, decimated afresh (zooming in shows detail). Worked
    out beside the request threads, at most ``series_queue`` windows at once (503 with
    ``Retry-After`` beyond), identical windows once."""
    path, sha = await asyncio.to_thread(_artifact_ref, st, who, session_id, "analysis")
    window: tuple[float, float] | None = None
    if t0 is not None or t1 is not None:
        lo = -math.inf if t0 is None else t0
        hi = math.inf if t1 is None else t1
        if not lo <= hi:
            raise ApiError(422, "bad_window", f"t0 ({t0}) must not be after t1 ({t1})")
        # zoom windows are many and each is asked once: rounded to 1 ms so pans reuse entries
        window = (round(lo, 3), round(hi, 3))
    try:
        body = await st.series.series_json(path, sha, kind, max_points, window)
    except SeriesBusyError as e:
        raise ApiError(503, "series_busy", f"{e}: try again in a moment",
                       {"retry_after_s": 1}) from e
    return Response(body, media_type="application/json")


@router.get("/{session_id}/agreement", responses=ERRORS)
def get_agreement(session_id: str, st: State, who: CurrentPrincipal,
                  points: Annotated[int, Query(ge=0, le=20_000, description="Bland–Altman "
                                               "points per segment and axis (0: none)")] = 0
                  ) -> dict[str, Any]:
    """RMSE, bias, limits of agreement with their intervals and n, per segment, axis and
    joint; with ``points`` the Bland–Altman scatter (mean, difference est − ref) per segment
    and axis and per joint and angle (``bland_altman_points[name][axis]``), evenly thinned."""
    with st.db.session() as s:
        sess = check_session(s, who, session_id, "view")
        if sess.analysis is None:
            raise ApiError(409, "not_ready", f"session {session_id} is {sess.state}")
        out: dict[str, Any] = {"agreement": sess.analysis.agreement,
                               "quality": sess.analysis.quality}
    if points:
        stored = stored_analysis(st, who, session_id)
        scatter: dict[str, dict[str, dict[str, list[float]]]] = {}
        for key, arr in stored.groups.get("ba", {}).items():
            seg, axis = key.split("/", 1)
            ok = arr[np.all(np.isfinite(arr), axis=1)]
            pick = ok[np.linspace(0, len(ok) - 1, min(points, len(ok))).astype(int)] \
                if len(ok) else ok
            scatter.setdefault(seg, {})[axis] = {"mean": pick[:, 0].round(4).tolist(),
                                                 "diff": pick[:, 1].round(4).tolist()}
        out["bland_altman_points"] = scatter
    return out



@router.get("/{session_id}/export/session", responses=ERRORS)
def export_session_file(session_id: str, request: Request, st: State, who: CurrentPrincipal
                        ) -> Response:
    data = Path(_artifact_ref(st, who, session_id, "recording", "use")[0]).read_bytes()
    name = f"{session_id}.gaitdash.zip"
    record(st, who, "export", session_id, request, kind="session", file=name)
    return Response(data, media_type="application/zip", headers={
        "Content-Disposition": f'attachment; filename="{name}"'})


@router.get("/{session_id}/export/raw", responses=ERRORS)
def export_raw(session_id: str, request: Request, st: State, who: CurrentPrincipal
               ) -> FileResponse:
    with st.db.session() as s:
        sess = check_session(s, who, session_id, "use")
        art = next((a for a in sess.artifacts if a.kind == "upload"), None)
        if art is None:
            raise ApiError(404, "no_raw", "this session has no raw upload")
        path = st.store.path(art.relpath)
        # several files were kept as one zip: named as what it is, not as the file list
        name = f"{session_id}-upload.zip" if path.name == RAW_SET_NAME \
            else display_name(sess.source_filename or "", fallback=path.name)
    record(st, who, "export", session_id, request, kind="raw")  # the name is the upload's
    return FileResponse(path, filename=name)


@router.get("/{session_id}/export/angles.csv", responses=ERRORS)
def export_angles(session_id: str, request: Request, st: State, who: CurrentPrincipal
                  ) -> PlainTextResponse:
    from app.exports import stored_angles_csv

    text = stored_angles_csv(stored_analysis(st, who, session_id, "use"),
                             session_id=session_id)
    record(st, who, "export", session_id, request, kind="angles.csv")
    return PlainTextResponse(text, media_type="text/csv")


@router.get("/{session_id}/export/opensense.sto", responses=ERRORS)
def export_sto(session_id: str, request: Request, st: State, who: CurrentPrincipal
               ) -> PlainTextResponse:
    from app.exports import stored_opensense_sto

    text = stored_opensense_sto(stored_analysis(st, who, session_id, "use"))
    record(st, who, "export", session_id, request, kind="opensense.sto")
    return PlainTextResponse(text, media_type="text/plain")
