"""Analyses in the background: a thread pool (the numba kernel releases the GIL) whose every
state change is a database row, so a restart neither loses nor hangs a job.

At start-up :meth:`JobRunner.recover` requeues jobs that were queued or running when the
process died (their input is an immutable artifact, so they can simply run again) and marks
live sessions that were still recording as ``interrupted``.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from sqlalchemy import select

from app.analysis_store import analysis_summary, analysis_to_npz
from app.db import Database
from app.errors import reason_of
from app.models import Analysis, Artifact, Job, Session, utcnow
from app.storage import ArtifactStore
from fusion import CalibrationRecord, FilterSettings, analyse_recording

__all__ = ["MAX_ATTEMPTS", "JobRunner", "reference_of"]

log = logging.getLogger("gaitdash.jobs")
MAX_ATTEMPTS = 3


def reference_of(recording: Any) -> dict[str, Any] | None:
    """The recording's reference as the page names it (``SensorConfig.reference_name``:
    "DMP", "Xsens" …), None when no module carries one."""
    if not any(sig.ref_quat is not None for sig in recording.modules.values()):
        return None
    cfg = recording.config
    return {"name": cfg.reference_name or "reference",
            "has_magnetometer": bool(cfg.reference_has_magnetometer)}


def usable_calibrations(records: dict[str, Any]) -> tuple[dict[str, CalibrationRecord],
                                                          list[str]]:
    """A session's copied calibration records that are plausible, and a note for each that is
    not (copied before records were checked): that module is analysed uncalibrated instead of
    failing the whole analysis."""
    usable, refused = {}, []
    for module, d in records.items():
        try:
            usable[module] = CalibrationRecord.from_dict(d)
        except (KeyError, TypeError, ValueError) as e:
            refused.append(f"{module}: its stored calibration was left out ({reason_of(e)}); "
                           "the module was analysed uncalibrated")
    return usable, refused


class JobRunner:
    def __init__(self, db: Database, store: ArtifactStore, *, workers: int = 1,
                 load_recording: Any = None, filter_settings: FilterSettings | None = None
                 ) -> None:
        self.db = db
        self.store = store
        #: the stage-1 form every analysis uses (stored with each analysis' settings)
        self.filter_settings = filter_settings or FilterSettings()
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="analysis")
        self._load_recording = load_recording
        self._lock = threading.Lock()

    def submit(self, session_id: str) -> str:
        with self.db.session() as s:
            job = Job(session_id=session_id, state="queued", stage="queued", progress=0.0)
            s.add(job)
            sess = s.get(Session, session_id)
            if sess is not None:
                sess.state = "analysing"
            s.flush()
            job_id = job.id
        self._pool.submit(self._run, job_id)
        return job_id

    def recover(self) -> dict[str, Any]:
        """Sweep states left by a crash: requeue jobs, interrupt unfinished recordings."""
        requeue: list[str] = []
        interrupted: list[str] = []
        failed = 0
        with self.db.session() as s:
            for job in s.scalars(select(Job).where(Job.state.in_(("queued", "running")))):
                if job.attempts >= MAX_ATTEMPTS:
                    job.state, job.error, job.finished_at = "failed", "gave up after " \
                        f"{job.attempts} attempts interrupted by restarts", utcnow()
                    job.session.state = "failed"
                    job.session.error = job.error
                    failed += 1
                else:
                    job.state, job.stage, job.progress = "queued", "queued (resumed)", 0.0
                    requeue.append(job.id)
            for sess in s.scalars(select(Session).where(Session.state.in_(("recording",
                                                                            "finalising")))):
                sess.state = "interrupted"
                interrupted.append(sess.id)
        for job_id in requeue:
            self._pool.submit(self._run, job_id)
        return {"requeued": len(requeue), "failed": failed,
                "interrupted": len(interrupted), "interrupted_ids": interrupted}

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    # -- the work ----------------------------------------------------------------------------
    def _progress(self, job_id: str, stage: str, progress: float) -> None:
        with self.db.session() as s:
            job = s.get(Job, job_id)
            if job is not None:
                job.stage, job.progress = stage, progress

    def _run(self, job_id: str) -> None:
        try:
            with self.db.session() as s:
                job = s.get(Job, job_id)
                if job is None or job.state not in ("queued",):
                    return
                job.state, job.stage, job.progress = "running", "loading", 5.0
                job.attempts += 1
                job.started_at = utcnow()
                session_id = job.session_id
                sess = job.session
                rec_art = next((a for a in sess.artifacts if a.kind == "recording"), None)
                if rec_art is None:
                    raise RuntimeError("the session has no recording artifact")
                relpath, digest = rec_art.relpath, rec_art.sha256
                calib = dict(sess.calibration_used or {})
                strides = [tuple(x) for x in (sess.import_report or {}).get("strides", [])]
            if not self.store.verify(relpath, digest):
                raise RuntimeError(f"recording artifact {relpath} fails its checksum")
            recording = self._load_recording(self.store.path(relpath).read_bytes())
            self._progress(job_id, "fusion", 30.0)
            cals, refused = usable_calibrations(calib)
            result = analyse_recording(recording, self.filter_settings, calibrations=cals,
                                       strides=strides or None)
            if refused:  # said where the clinician reads the analysis' notes
                result = dataclasses.replace(result, notes=(*result.notes, *refused))
            self._progress(job_id, "storing", 90.0)
            stored = self.store.put_bytes(session_id, "analysis.npz", analysis_to_npz(result))
            summary = analysis_summary(result)
            with self.db.session() as s:
                done = s.get(Session, session_id)
                if done is None:  # deleted meanwhile: its files went with it
                    return
                for old in [a for a in done.artifacts if a.kind == "analysis"]:
                    s.delete(old)
                if done.analysis is not None:
                    s.delete(done.analysis)
                    s.flush()
                s.add(Artifact(session_id=session_id, kind="analysis", relpath=stored.relpath,
                               sha256=stored.sha256, size_bytes=stored.size_bytes))
                s.add(Analysis(session_id=session_id, settings=summary["settings"],
                               quality=summary["quality"], agreement=summary["agreement"],
                               notes=summary["notes"], withheld=summary.get("withheld") or {},
                               reference=reference_of(recording),
                               range_flags=summary.get("range_flags") or {}))
                done.state = "ready"
                done.error = None
                job = s.get(Job, job_id)
                assert job is not None
                job.state, job.stage, job.progress, job.finished_at = "done", "done", 100.0, \
                    utcnow()
        except Exception as e:  # any failure is shown on the session, never swallowed
            log.exception("analysis job %s failed", job_id)
            with self.db.session() as s:
                job = s.get(Job, job_id)
                if job is not None:
                    job.state, job.error, job.finished_at = "failed", str(e), utcnow()
                    job.session.state = "failed"
                    job.session.error = f"analysis failed: {e}"
