"""Xsens sensor → segment mapping: inspect a file set without storing anything (the upload
page's selectors), and re-map a stored Xsens session (re-import from its kept upload, then
re-analyse; the session keeps its id)."""

from __future__ import annotations

import asyncio
import tempfile
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request
from pydantic import Field

from app.access import check_session
from app.audit import record
from app.auth import Clinician
from app.errors import ApiError
from app.importers import ImportFormatError, MappingError
from app.importers.xsens_inspect import HEAD_BYTES, inspect_xsens_set
from app.ingest import import_error_detail, raw_upload_files, run_import, store_recording
from app.inputs import ApiIn
from app.main import AppState
from app.models import Session
from app.placements import recall
from app.routers.sessions import (
    ERRORS,
    SessionOut,
    State,
    UploadSlot,
    _out,
    checked_mapping,
    remember_placements,
)
from app.upload import read_multipart

router = APIRouter(prefix="/api/sessions", tags=["sessions"])

INSPECT_SCHEMA = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object",
            "required": ["file"],
            "properties": {
                "file": {"type": "array", "items": {"type": "string", "format": "binary"},
                         "description": "the files of an upload under their names: Xsens "
                                        f".txt exports (the first {HEAD_BYTES} bytes of each "
                                        "suffice) and an optional myIMUMappings.xml"},
            }}}},
    }
}
#: states in which a session's recording may not be replaced (an analysis or capture runs)
BUSY_STATES = ("recording", "finalising", "analysing")


class MappingIn(ApiIn):
    mapping: dict[str, str] = Field(description="device id → segment (pelvis, left_thigh, "
                                    "…), module id, OpenSim name or \"ignore\"; the devices "
                                    "not named are left out")


@router.post("/inspect", openapi_extra=INSPECT_SCHEMA, responses=ERRORS)
async def inspect_upload(request: Request, st: State, who: Clinician,
                         _slot: UploadSlot) -> dict[str, Any]:
    """What an upload's files are, before uploading them for good: each Xsens device with
    its files and the segment offered for it (from a myIMUMappings.xml in the set, else this
    account's previous placement of the device, else a module id in the file name).
    Nothing is stored; ``{"xsens": false, …}`` when the set is not Xsens exports."""
    form = await read_multipart(request, st.store, st.settings.max_upload_bytes)
    try:
        if not form.files:
            raise ApiError(400, "no_file", "the upload has no file part")
        remembered = await asyncio.to_thread(recall, st.db, who.id)
        return await asyncio.to_thread(inspect_xsens_set, [f.path for f in form.files],
                                       [f.filename for f in form.files], remembered)
    except ImportFormatError as e:
        raise ApiError(422, "bad_file", str(e), import_error_detail(e)) from e
    finally:
        form.discard()


@router.put("/{session_id}/mapping", status_code=202, responses=ERRORS)
async def remap_session(session_id: str, body: MappingIn, request: Request, st: State,
                        who: Clinician, _slot: UploadSlot) -> SessionOut:
    """Change a stored Xsens session's sensor → segment mapping (its owner only): the kept
    upload is imported again with ``mapping`` (complete: devices not named are left out)
    and analysed again; the session keeps its id. A mapping the import refuses changes
    nothing (400 two sensors on one segment, 422 files that do not fit together)."""
    with st.db.session() as s:
        sess = check_session(s, who, session_id, "own")
        if sess.source_format != "xsens":
            raise ApiError(409, "not_xsens", f"session {session_id} is not an Xsens upload "
                           f"({sess.source_format}): it has no sensor mapping")
        if sess.state in BUSY_STATES:
            raise ApiError(409, "busy", f"session {session_id} is {sess.state}: change the "
                           "mapping when that has finished")
    mapping = checked_mapping(body.mapping)
    with tempfile.TemporaryDirectory(prefix="gaitdash-remap-") as tmp:
        try:
            paths, names = await asyncio.to_thread(raw_upload_files, st, session_id, Path(tmp))
        except LookupError as e:
            raise ApiError(409, "no_raw_upload", f"{e}: it cannot be re-imported") from e
        devices = await asyncio.to_thread(_devices, paths, names)
        complete = {dev: "ignore" for dev in devices} | mapping
        try:
            result = await asyncio.get_running_loop().run_in_executor(
                st.import_pool, run_import, paths, names, "xsens", {}, complete)
        except MappingError as e:
            raise ApiError(400, "bad_mapping", f"mapping: {e.reason}",
                           import_error_detail(e)) from e
        except ImportFormatError as e:
            raise ApiError(422, "bad_file", str(e), import_error_detail(e)) from e
    await asyncio.to_thread(_replace, st, who.id, session_id, result)
    report = result.report
    await asyncio.to_thread(record, st, who, "remap", session_id, request,
                            sensors=len(report.get("sensors") or {}),
                            ignored=len(report.get("ignored") or []))
    st.jobs.submit(session_id)
    with st.db.session() as s:
        return _out(check_session(s, who, session_id, "own"), detail=True)


def _devices(paths: list[str], names: list[str]) -> list[str]:
    """The device ids of a kept upload (so that devices the new mapping omits are left out,
    not taken from the upload's myIMUMappings.xml)."""
    found = inspect_xsens_set(paths, names)
    return [d["device_id"] for d in found.get("devices", [])]


def _replace(st: AppState, owner: str, session_id: str, result: Any) -> None:
    store_recording(st, session_id, result.recording, source="xsens")
    with st.db.session() as s:
        sess = s.get(Session, session_id)
        if sess is not None:
            sess.import_report = result.report
            sess.device_config = result.recording.metadata.get("device_config")
    remember_placements(st, owner, result.report)
