"""From an uploaded file (or the synthetic demo) to a stored session with its analysis queued.

The imported recording is stored once, as a gaitdash session export (the same format a user
can download and move to another installation), so every later step — analysis, re-analysis,
export — starts from one immutable, checksummed artifact.
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import select

from app.access import own_subject_or_new
from app.importers import ImportFormatError
from app.importers.session_format import export_session
from app.models import Artifact, Session, check_subject_code
from fusion import Recording

__all__ = ["RAW_SET_NAME", "import_error_detail", "raw_upload_files", "run_import",
           "store_recording", "store_session"]

#: the artifact holding an upload of several files (an Xsens set): the files under their
#: upload names, so the session can be re-imported (re-mapped) from exactly what was sent
RAW_SET_NAME = "upload-set.zip"


def _subject_id(db_session: Any, code: str | None, created_by: str) -> str | None:
    """The id of ``created_by``'s own subject ``code``, created if new (codes are per
    account: another clinician's subject of the same code is never attached to)."""
    if not code:
        return None
    check_subject_code(code)
    return str(own_subject_or_new(db_session, created_by, code).id)


def store_recording(st: Any, session_id: str, recording: Recording, *, source: str,
                    name: str = "recording.gaitdash.zip") -> None:
    """Write a session's recording (as a session export) and make it *the* recording
    artifact the analysis reads, replacing any earlier one."""
    blob = export_session(recording, {"session_id": session_id, "source": source})
    f = st.store.put_bytes(session_id, name, blob)  # same name: the file was replaced
    with st.db.session() as s:
        for old in s.scalars(select(Artifact).where(Artifact.session_id == session_id,
                                                    Artifact.kind == "recording")):
            if old.relpath != f.relpath:  # a recording under another name is superseded
                st.store.path(old.relpath).unlink(missing_ok=True)
            s.delete(old)
        s.flush()
        s.add(Artifact(session_id=session_id, kind="recording", relpath=f.relpath,
                       sha256=f.sha256, size_bytes=f.size_bytes))


def store_session(st: Any, recording: Recording, *, owner: str, source_format: str,
                  source_filename: str, subject_code: str | None = None, notes: str = "",
                  report: dict[str, Any] | None = None, raw_upload: Path | None = None,
                  raw_files: Sequence[tuple[Path, str]] | None = None,
                  calibration_used: dict[str, Any] | None = None) -> str:
    """Store the recording (and the raw upload, if any: one file as it came, several —
    ``raw_files``, (path, upload name) — as one zip) and queue its analysis.

    Without an explicit ``calibration_used`` the modules' newest calibration records are
    used, copied into the session so later calibrations never change this analysis.
    """
    if calibration_used is None:
        from app.routers.modules import current_calibrations

        calibration_used = current_calibrations(st)
    with st.db.session() as s:
        sess = Session(owner=owner, state="finalising", source_format=source_format,
                       source_filename=source_filename, notes=notes,
                       subject_id=_subject_id(s, subject_code, owner),
                       device_config=recording.metadata.get("device_config"),
                       import_report=report or {}, calibration_used=calibration_used or {})
        s.add(sess)
        s.flush()
        session_id = str(sess.id)
    try:
        store_recording(st, session_id, recording, source=source_format)
        if raw_upload is not None:
            suffix = Path(source_filename).suffix or ".bin"
            f = st.store.put_file(session_id, f"upload{suffix}", raw_upload)
            with st.db.session() as s:
                s.add(Artifact(session_id=session_id, kind="upload", relpath=f.relpath,
                               sha256=f.sha256, size_bytes=f.size_bytes))
        elif raw_files:
            f = st.store.put_file(session_id, RAW_SET_NAME, _zip_files(st, raw_files))
            with st.db.session() as s:
                s.add(Artifact(session_id=session_id, kind="upload", relpath=f.relpath,
                               sha256=f.sha256, size_bytes=f.size_bytes))
    except Exception:
        st.store.delete_session(session_id)
        with st.db.session() as s:
            obj = s.get(Session, session_id)
            if obj is not None:
                s.delete(obj)
        raise
    st.jobs.submit(session_id)
    return session_id


def _member_name(name: str, k: int) -> str:
    base = Path(name.replace("\\", "/")).name
    return base if base not in ("", ".", "..") else f"file{k + 1}"


def _zip_files(st: Any, files: Sequence[tuple[Path, str]]) -> Path:
    """The files in one zip (a temp file of the store), each under its upload name."""
    tmp = st.store.temp_file(".zip")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as z:
        for k, (path, name) in enumerate(files):
            z.write(path, _member_name(name, k))
    return Path(tmp)


def raw_upload_files(st: Any, session_id: str, dest: Path) -> tuple[list[str], list[str]]:
    """A session's raw upload unpacked into ``dest``: (paths, upload names), checksum
    verified. Raises LookupError when the session kept none (uploaded before sets were
    kept, or live)."""
    with st.db.session() as s:
        sess = s.get(Session, session_id)
        art = next((a for a in sess.artifacts if a.kind == "upload"), None) if sess else None
        if sess is None or art is None:
            raise LookupError(f"session {session_id} kept no raw upload")
        relpath, digest, filename = art.relpath, art.sha256, sess.source_filename
    if not st.store.verify(relpath, digest):
        raise RuntimeError(f"raw upload {relpath} fails its checksum")
    src = st.store.path(relpath)
    if Path(relpath).name != RAW_SET_NAME:  # one file, as it came
        return [str(src)], [filename or src.name]
    paths, names = [], []
    with zipfile.ZipFile(src) as z:
        for k, info in enumerate(z.infolist()):
            name = _member_name(info.filename, k)
            target = dest / f"{k:02d}-{name}"
            with z.open(info) as fin, open(target, "wb") as fout:
                while chunk := fin.read(1 << 20):
                    fout.write(chunk)
            paths.append(str(target))
            names.append(name)
    return paths, names


def import_error_detail(e: ImportFormatError) -> dict[str, Any]:
    """Where the file is wrong (file, line, column), for the client to point at."""
    return {k: v for k, v in e.to_dict().items() if v is not None}



def run_import(paths: list[str], names: list[str], fmt: str, options: dict[str, Any],
               mapping: dict[str, str] | None) -> Any:
    """Import uploaded files (runs in the import process pool: arguments are plain data) —
    and refuse a recording the analysis can make nothing of (:mod:`app.importers.viability`:
    too short, timestamps not seconds), so it never becomes a session bound to fail."""
    from app.importers.registry import import_file, import_files, import_xsens_files
    from app.importers.viability import check_analysable

    ps = [Path(p) for p in paths]
    if fmt == "xsens":
        result = import_xsens_files(ps, names, mapping, options=options)
    else:
        if mapping:
            options = {**options, "mapping": mapping}
        if len(ps) > 1:  # a capture with its sidecar, or an Xsens set
            result = import_files(ps, names, fmt=None if fmt == "auto" else fmt,
                                  options=options)
        else:
            result = import_file(ps[0], filename=names[0],
                                 fmt=None if fmt == "auto" else fmt, options=options)
    sensors = result.report.get("sensors") if result.format == "xsens" else None
    files = {seg: str(v["file"]) for seg, v in (sensors or {}).items()
             if isinstance(v, dict) and v.get("file")}  # each Xsens module's own file
    check_analysable(result.recording, str(result.report.get("file") or ", ".join(names)),
                     files)
    return result
