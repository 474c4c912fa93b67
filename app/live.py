"""Live capture: serial link → journal → streaming fusion → newest state for WebSockets.

One capture at a time (one suit, one process). The serial link's raw capture file *is* the
session's journal: append-only, unbuffered, fsync ≤ 1 s (``hardware/capture.py``), written
before anything else sees the bytes. A consumer thread decodes frames, runs
:class:`hardware.live.LiveFusion` and publishes the newest state with a tick counter; WebSocket
handlers send the newest state at display rate, so a slow client skips ticks instead of
building a backlog, and ingestion never waits for any client. Stop turns the journal into a
stored session with the full batch analysis; a server killed mid-capture finds the session as
``recording`` at start-up and recovers it, up to the last flushed byte, as ``interrupted``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from app.models import Artifact, Session, utcnow
from app.storage import sha256_file
from hardware.live import LiveFusion
from hardware.serial_link import SerialLink

__all__ = ["JOURNAL_NAME", "CalibrationBusyError", "LiveManager", "LiveSnapshot", "recover_journal"]

log = logging.getLogger("gaitdash.live")
JOURNAL_NAME = "live.cap"


@dataclass(frozen=True)
class LiveSnapshot:
    """What a WebSocket sends: the newest fused state and the link's health."""

    tick: int
    session_id: str | None
    time_s: float | None
    sensors: dict[str, list[float]] = field(default_factory=dict)
    segments: dict[str, list[float]] = field(default_factory=dict)
    joints: dict[str, list[float]] = field(default_factory=dict)
    link: dict[str, Any] = field(default_factory=dict)
    frames: int = 0
    last_seq: int | None = None  # raw u16 sequence number of the newest frame fused
    mag_disturbed: list[str] = field(default_factory=list)  # segments, heading from the gyro
    #: knee angles with the shank's heading from the hinge (once each knee's axes are known)
    hinge_knees: dict[str, list[float]] = field(default_factory=dict)
    gyro_saturated: list[str] = field(default_factory=list)  # segments clipping (≤ 3 s ago)
    gyro_range_dps: int | None = None  # the suit's configured gyro range

    def to_json(self) -> dict[str, Any]:
        return {"tick": self.tick, "session_id": self.session_id, "time_s": self.time_s,
                "sensors": self.sensors, "segments": self.segments, "joints": self.joints,
                "link": self.link, "frames": self.frames, "last_seq": self.last_seq,
                "mag_disturbed": self.mag_disturbed, "hinge_knees": self.hinge_knees,
                "gyro_saturated": self.gyro_saturated, "gyro_range_dps": self.gyro_range_dps}


def _floats(a: Any) -> list[float]:
    return [float(x) if np.isfinite(x) else 0.0 for x in np.asarray(a).ravel()]


class CalibrationBusyError(RuntimeError):
    """Another module's guided figure-eight is in progress."""


class LiveManager:
    """Start, stop and observe the one live capture of this process."""

    def __init__(self, state: Any) -> None:
        self.st = state
        self._lock = threading.Lock()
        self._link: SerialLink | None = None
        self._fusion: LiveFusion | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._session_id: str | None = None
        self._owner: str | None = None  # who started the capture: only they operate it
        self._snapshot = LiveSnapshot(0, None, None)
        self._frames = 0
        self._recent: deque[Any] = deque(maxlen=256)  # ≈ 6 s at 40 Hz, for the check
        self._config: Any = None
        self._calibrations: dict[str, Any] = {}
        self._calibration_capture: Any = None  # a guided figure-eight in progress

    @property
    def active(self) -> bool:
        return self._link is not None

    @property
    def session_id(self) -> str | None:
        """The running capture's session (None when stopped): the snapshot names it only
        once its first frame has been fused."""
        return self._session_id

    @property
    def owner(self) -> str | None:
        """The principal id of whoever started the running capture (None when stopped)."""
        return self._owner if self._link is not None else None

    @property
    def snapshot(self) -> LiveSnapshot:
        return self._snapshot

    def start(self, port: str, mode: str, owner: str, subject_id: str | None = None) -> str:
        with self._lock:
            if self._link is not None:  # no id: the asker may not be its owner
                raise RuntimeError("a live capture is running: one at a time (the suit has "
                                   "one radio link)")
            from app.routers.modules import current_calibrations
            from fusion import CalibrationRecord

            cal_dicts = current_calibrations(self.st)
            with self.st.db.session() as s:
                sess = Session(owner=owner, state="recording", source_format="live",
                               source_filename=port, subject_id=subject_id,
                               import_report={"xbee_mode": mode}, calibration_used=cal_dicts)
                s.add(sess)
                s.flush()
                session_id = str(sess.id)
            folder = self.st.store.root / session_id
            folder.mkdir(parents=True, exist_ok=True)
            link = SerialLink(port, mode=mode, capture_path=folder / JOURNAL_NAME)  # type: ignore[arg-type]
            link.start()
            self._link, self._session_id, self._owner = link, session_id, owner
            self._calibrations = {m: CalibrationRecord.from_dict(d)
                                  for m, d in cal_dicts.items()}
            self._fusion = LiveFusion(self._calibrations, self.st.settings.filter_settings())
            self._frames = 0
            self._stop.clear()
            self._thread = threading.Thread(target=self._consume, name="live-fusion",
                                            daemon=True)
            self._thread.start()
            return session_id

    def _consume(self) -> None:
        assert self._link is not None and self._fusion is not None
        tick = self._snapshot.tick
        last_health = time.monotonic()
        while not self._stop.is_set():
            frames = self._link.read_frames(timeout=0.05)
            if not frames:
                # no data: the link's health still changes (unplugged, reconnecting) and must
                # reach the page rather than the last "open" seen
                if time.monotonic() - last_health > 0.25:
                    last_health = time.monotonic()
                    self._snapshot = replace(self._snapshot, link=self._link_health())
                continue
            last_health = time.monotonic()
            data = [f for f in frames if hasattr(f, "modules")]
            self._frames += len(data)
            self._recent.extend(data)
            self._config = next((f.config for f in frames if hasattr(f, "config")),
                                self._config)
            capture = self._calibration_capture
            if capture is not None:
                capture.push(frames)
            try:
                state = self._fusion.push(frames)
            except Exception:  # a bad chunk must not end the capture; the journal has it
                log.exception("live fusion failed on a chunk")
                continue
            tick += 1
            self._snapshot = LiveSnapshot(
                tick=tick, session_id=self._session_id,
                time_s=state.time_s if np.isfinite(state.time_s) else None,
                sensors={k: _floats(v) for k, v in state.sensor_quat.items()},
                segments={k: _floats(v) for k, v in state.segment_quat.items()},
                joints={k: _floats(v) for k, v in state.joint_angles_deg.items()},
                link=self._link_health(),
                frames=self._frames, last_seq=data[-1].seq if data else self._snapshot.last_seq,
                mag_disturbed=list(state.magnetically_disturbed),
                hinge_knees={k: _floats(v) for k, v in state.hinge_knee_angles_deg.items()},
                gyro_saturated=list(state.gyro_saturated),
                gyro_range_dps=None if self._fusion.config is None
                else int(self._fusion.config.gyro_range_dps))

    def _link_health(self) -> dict[str, Any]:
        assert self._link is not None
        stats = self._link.stats()
        return {"state": stats.state, "frames_per_s": round(stats.frames_per_s, 1),
                "bytes_per_s": round(stats.bytes_per_s), "crc_errors": stats.crc_errors,
                "dropped_frames": stats.dropped_frames, "reconnects": stats.reconnects}

    def check(self, seconds: float = 2.0) -> dict[str, Any]:
        """The pre-recording check over the last ``seconds``: which modules stream, the
        link's health, and per module stillness, gravity magnitude and field norm."""
        if self._link is None:
            raise RuntimeError("no live capture is running")
        stats = self._link.stats()
        frames = list(self._recent)
        out: dict[str, Any] = {"link": {"state": stats.state,
                                        "frames_per_s": round(stats.frames_per_s, 1),
                                        "crc_errors": stats.crc_errors,
                                        "dropped_frames": stats.dropped_frames},
                               "modules": {}, "ready": False}
        if self._config is None or len(frames) < 4:
            out["problems"] = ["no data yet"]
            return out
        from hardware.decoded import frames_to_recording

        t_end = frames[-1].timestamp_us
        recent = [f for f in frames if (t_end - f.timestamp_us) % (1 << 32) <= seconds * 1e6]
        rec = frames_to_recording(recent, self._config)
        problems: list[str] = []
        for seg, sig in rec.modules.items():
            acc = sig.specific_force()
            gyr = sig.gyro_rates()
            assert acc is not None and gyr is not None
            g = float(np.nanmean(np.linalg.norm(acc, axis=1)))
            motion = float(np.nanmax(np.linalg.norm(gyr - np.nanmean(gyr, axis=0), axis=1)))
            still = motion < 0.1
            fresh = sig.mag_valid
            mag = None if sig.mag is None or fresh is None or not np.any(fresh) else \
                float(np.nanmedian(np.linalg.norm(sig.mag[fresh], axis=1)))
            # received = the module's data arrived; a clipped gyro arrived too (flagged): it
            # is a range problem, not a radio one, and is counted apart
            raw = sig.gyr_increment_rad if sig.gyr_increment_rad is not None else gyr
            received = np.all(np.isfinite(raw), axis=1)
            clipped = (float(np.mean(~sig.gyr_valid[received]))
                       if sig.gyr_valid is not None and np.any(received) else 0.0)
            out["modules"][seg] = {"module": sig.module,
                                   "present": float(np.mean(received)),
                                   "gyro_clipped": round(clipped, 3),
                                   "gravity_m_s2": round(g, 3), "still": still,
                                   "max_rotation_rad_s": round(motion, 3),
                                   "field_norm_uT": None if mag is None else round(mag, 2)}
            cal = self._calibrations.get(sig.module)
            warnings: list[str] = []
            if cal is not None and sig.mag is not None:
                from fusion.calibration import check_field

                warnings = check_field(cal, sig.mag, acc, None, mag_valid=sig.mag_valid,
                                       acc_valid=sig.acc_valid)
                out["modules"][seg]["field_check"] = warnings
                problems.extend(warnings)
            out["modules"][seg]["calibration"] = _calibration_state(cal, warnings)
            if abs(g - 9.81) > 0.5:
                problems.append(f"{sig.module} ({seg}): |acc| {g:.2f} m/s² is not gravity")
            if not still:
                problems.append(f"{sig.module} ({seg}) is moving: stand still")
        missing = {f"M{i + 1}" for i in range(7)} - {s.module for s in rec.modules.values()}
        problems += [f"{m} is not streaming" for m in sorted(missing)]
        out["swaps"] = self._swap_check(frames)
        problems += out["swaps"]["suspects"]
        out["problems"] = problems
        out["ready"] = not problems and stats.state == "open"
        return out

    def _swap_check(self, frames: list[Any]) -> dict[str, Any]:
        """Suspected module swaps over the recent frames (``fusion.swaps``): it needs a few
        steps of walking, so standing it says so instead of judging."""
        from fusion.swaps import suspected_swaps
        from hardware.decoded import frames_to_recording

        rec = frames_to_recording(frames, self._config)
        gyr = {seg: g for seg, sig in rec.modules.items()
               if (g := sig.gyro_rates()) is not None}
        rate = self._config.sample_rate_hz / self._config.stream_divider
        if len({len(g) for g in gyr.values()}) != 1:
            return {"walking": False, "suspects": [],
                    "note": "modules do not share the window: swap check skipped"}
        result = suspected_swaps(gyr, rate)
        return {"walking": result.walking, "suspects": result.suspects,
                "note": None if result.walking else "walk a few steps to check that no "
                "modules are swapped (left/right, thigh/shank)"}

    # ------------------------------------------------------- guided figure-eight calibration

    def start_calibration(self, module: str) -> None:
        """Collect ``module``'s frames from now on for its figure-eight (one at a time)."""
        from hardware.calibration_capture import CalibrationCapture

        if self._link is None:
            raise RuntimeError("no live capture is running")
        running = self._calibration_capture
        if running is not None:
            raise CalibrationBusyError(f"the figure-eight of {running.module} is running: finish "
                                  "or cancel it first (one module at a time)")
        capture = CalibrationCapture(module)
        if self._config is not None:  # the link's configuration frame came before
            from hardware.frames import ConfigFrame

            capture.push([ConfigFrame(seq=0, timestamp_us=0, config=self._config)])
        self._calibration_capture = capture

    def calibration_progress(self) -> dict[str, Any]:
        capture = self._calibration_capture
        if capture is None:
            raise RuntimeError("no calibration capture is running")
        p = capture.progress()
        return {"module": capture.module, "seconds": round(p.seconds, 1),
                "mag_samples": p.mag_samples, "octants_covered": p.octants_covered,
                "enough": p.enough}

    def finish_calibration(self) -> Any:
        """Fit the record from the captured figure-eight (ValueError if it cannot be fitted);
        the capture ends either way."""
        capture, self._calibration_capture = self._calibration_capture, None
        if capture is None:
            raise RuntimeError("no calibration capture is running")
        record = capture.finish()
        self._calibrations[record.module] = record  # the live fusion's next sessions use it
        return record

    def cancel_calibration(self) -> None:
        self._calibration_capture = None

    def stop(self) -> str:
        """Stop the link, turn the journal into a stored session and queue its analysis."""
        with self._lock:
            if self._link is None or self._session_id is None:
                raise RuntimeError("no live capture is running")
            self._stop.set()
            if self._thread is not None:
                self._thread.join(timeout=5)
            self._link.stop()
            session_id = self._session_id
            self._link = self._fusion = self._thread = None
            self._session_id = self._owner = None
        with self.st.db.session() as s:
            sess = s.get(Session, session_id)
            if sess is not None:
                sess.state = "finalising"
        finalise_journal(self.st, session_id, final_state=None)
        return session_id


#: a calibration older than this is "stale": the suit's hard iron drifts (batteries, mounts)
CALIBRATION_STALE_DAYS = 30


def _calibration_state(cal: Any, field_warnings: list[str]) -> str:
    """"missing", "stale" (old, or today's field disagrees with it) or "ok": the live view
    offers the guided figure-eight for the first two."""
    if cal is None:
        return "missing"
    created = getattr(cal, "created", None)
    if field_warnings:
        return "stale"
    if isinstance(created, str):
        try:
            created = datetime.fromisoformat(created)
        except ValueError:
            return "stale"
    if isinstance(created, datetime):
        if created.tzinfo is None:
            created = created.replace(tzinfo=UTC)
        if datetime.now(UTC) - created > timedelta(days=CALIBRATION_STALE_DAYS):
            return "stale"
    return "ok"


def _journal(st: Any, session_id: str) -> Path:
    return Path(st.store.root) / session_id / JOURNAL_NAME


def finalise_journal(st: Any, session_id: str, *, final_state: str | None) -> bool:
    """Decode a session's journal into its recording artifact; analyse (``final_state`` None)
    or just mark the session (e.g. ``"interrupted"``). False if the journal holds no data."""
    from app.importers.capture_format import import_capture
    from app.ingest import store_recording

    path = _journal(st, session_id)
    sidecar = path.with_name(path.name + ".json")
    try:
        recording = import_capture(path.read_bytes(), filename=path.name,
                                   sidecar=sidecar.read_bytes() if sidecar.exists() else None)
    except Exception as e:  # nothing decodable: keep the journal, say why
        with st.db.session() as s:
            sess = s.get(Session, session_id)
            if sess is not None:
                sess.state = final_state or "failed"
                sess.error = f"live journal: {e}"
        return False
    store_recording(st, session_id, recording, source="live")
    with st.db.session() as s:
        s.add(Artifact(session_id=session_id, kind="upload",
                       relpath=f"{session_id}/{JOURNAL_NAME}",
                       sha256=sha256_file(path), size_bytes=path.stat().st_size))
        sess = s.get(Session, session_id)
        if sess is not None:
            sess.device_config = recording.metadata.get("device_config")
            if final_state is not None:
                sess.state = final_state
                sess.updated_at = utcnow()
    if final_state is None:
        st.jobs.submit(session_id)
    return True


def recover_journal(st: Any, session_id: str) -> bool:
    """A capture the server did not live to stop: keep every flushed frame, ``interrupted``."""
    if not _journal(st, session_id).exists():
        return False
    return finalise_journal(st, session_id, final_state="interrupted")
