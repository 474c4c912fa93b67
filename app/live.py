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
from hardware.protocol import UART_BYTES_PER_S
from hardware.serial_link import SerialLink

__all__ = ["JOURNAL_NAME", "CalibrationBusyError", "LiveManager", "LiveSnapshot",
           "NotConnectedError", "recover_journal"]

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
    connected: bool = False  # the link is open (False: the stats above are not the link's)
    recording: bool = False  # a session is being recorded (``session_id``)
    link_id: int = 0  # which connection this state is of

    def to_json(self) -> dict[str, Any]:
        return {"tick": self.tick, "session_id": self.session_id, "time_s": self.time_s,
                "connected": self.connected, "recording": self.recording,
                "sensors": self.sensors, "segments": self.segments, "joints": self.joints,
                "link": self.link, "frames": self.frames, "last_seq": self.last_seq,
                "mag_disturbed": self.mag_disturbed, "hinge_knees": self.hinge_knees,
                "gyro_saturated": self.gyro_saturated, "gyro_range_dps": self.gyro_range_dps}


def _floats(a: Any) -> list[float]:
    return [float(x) if np.isfinite(x) else 0.0 for x in np.asarray(a).ravel()]


class CalibrationBusyError(RuntimeError):
    """Another module's guided figure-eight is in progress."""


class NotConnectedError(RuntimeError):
    """The suit is not connected (connect before recording)."""


class LiveManager:
    """Connect, record, stop and observe the one live capture of this process.

    Connecting opens the link and runs the fusion (the pre-recording check, the guided
    calibration and the live view need it) but stores nothing; recording creates the session
    and starts its journal on the open link; stopping finalises the session and, unless told
    to stay connected, closes the link. Whoever connected owns the capture until it is
    disconnected. Times in the snapshot count from the recording's first journal frame (before
    recording: from the connection's first frame), so the live view and the stored session
    both start at 0.
    """

    def __init__(self, state: Any) -> None:
        self.st = state
        self._lock = threading.Lock()
        self._link: SerialLink | None = None
        self._fusion: LiveFusion | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._session_id: str | None = None
        self._owner: str | None = None  # who connected: only they operate the capture
        self._port: str | None = None
        self._mode = "at"
        self._link_id = 0  # one per connection: what a socket was allowed to see is per link
        self._zero_us: float | None = None  # the time origin, device µs on the live clock
        self._zero_from: Path | None = None  # a journal whose first frame becomes the origin
        self._snapshot = LiveSnapshot(0, None, None)
        self._frames = 0
        self._recent: deque[Any] = deque(maxlen=256)  # ≈ 6 s at 40 Hz, for the check
        self._config: Any = None
        self._calibrations: dict[str, Any] = {}
        self._calibration_source: dict[str, str] = {}  # module → "stored" | "emulator" | …
        self._calibration_capture: Any = None  # a guided figure-eight in progress

    @property
    def active(self) -> bool:
        """The link is open (connected, recording or not)."""
        return self._link is not None

    @property
    def connected(self) -> bool:
        return self._link is not None

    @property
    def recording(self) -> bool:
        return self._session_id is not None

    @property
    def link_id(self) -> int:
        return self._link_id

    @property
    def session_id(self) -> str | None:
        """The session being recorded (None when not recording): the snapshot names it only
        once a frame has been fused since the recording started."""
        return self._session_id

    @property
    def owner(self) -> str | None:
        """The principal id of whoever connected the running capture (None when stopped)."""
        return self._owner if self._link is not None else None

    @property
    def port(self) -> str | None:
        return self._port if self._link is not None else None

    @property
    def snapshot(self) -> LiveSnapshot:
        return self._snapshot

    def _emulator(self) -> Any:
        """The server's own emulated suit, if that is what the link is open on."""
        emu = getattr(self.st, "emulator", None)
        return emu if emu is not None and self._port == emu.path else None

    def connect(self, port: str, mode: str, owner: str) -> None:
        """Open the link on ``port`` and fuse its frames; nothing is stored (RuntimeError if a
        capture is connected already: one suit, one radio link)."""
        with self._lock:
            if self._link is not None:  # no id, no owner: the asker may not be its owner
                raise RuntimeError("the suit is connected already: one capture at a time "
                                   "(the suit has one radio link)")
            from app.routers.modules import current_calibrations
            from fusion import CalibrationRecord

            link = SerialLink(port, mode=mode)  # type: ignore[arg-type]  # ValueError: mode
            self._port, self._mode = port, mode
            self._calibrations = {m: CalibrationRecord.from_dict(d)
                                  for m, d in current_calibrations(self.st).items()}
            self._calibration_source = dict.fromkeys(self._calibrations, "stored")
            emulator = self._emulator()
            if emulator is not None and hasattr(emulator, "calibrations"):
                # the emulated modules' own figure-eights (the lab's suit): not stored, so a
                # real suit on this database never inherits them
                offered = emulator.calibrations()
                self._calibrations.update(offered)
                self._calibration_source.update(dict.fromkeys(offered, "emulator"))
            link.start()
            self._link, self._owner = link, owner
            self._link_id += 1
            self._session_id = None
            self._zero_us, self._zero_from = None, None
            self._recent.clear()
            self._config = None
            self._calibration_capture = None
            self._fusion = LiveFusion(self._calibrations, self.st.settings.filter_settings())
            self._frames = 0
            self._snapshot = LiveSnapshot(self._snapshot.tick + 1, None, None,
                                          link=self._link_health(), connected=True,
                                          link_id=self._link_id)
            self._stop.clear()
            self._thread = threading.Thread(target=self._consume, name="live-fusion",
                                            daemon=True)
            self._thread.start()

    def record(self, subject_id: str | None = None) -> str:
        """Start recording on the open link: a new session (its calibrations: the ones the
        fusion uses now) and its journal, from the next byte received."""
        with self._lock:
            if self._link is None or self._owner is None:
                raise NotConnectedError("the suit is not connected: connect first")
            if self._session_id is not None:
                raise RuntimeError("a recording is running: stop it first (one at a time)")
            with self.st.db.session() as s:
                sess = Session(owner=self._owner, state="recording", source_format="live",
                               source_filename=self._port or "", subject_id=subject_id,
                               import_report={"xbee_mode": self._mode},
                               calibration_used={m: c.to_dict()
                                                 for m, c in self._calibrations.items()})
                s.add(sess)
                s.flush()
                session_id = str(sess.id)
            folder = self.st.store.root / session_id
            folder.mkdir(parents=True, exist_ok=True)
            self._link.begin_capture(folder / JOURNAL_NAME)
            self._zero_from = folder / JOURNAL_NAME  # the origin: its first frame
            self._session_id = session_id
            emulator = self._emulator()
            if emulator is not None and hasattr(emulator, "walk"):
                emulator.walk()  # the emulated subject walks the protocol now
            return session_id

    def start(self, port: str, mode: str, owner: str, subject_id: str | None = None) -> str:
        """Connect (if ``owner`` has not) and record at once: the API's one-call form."""
        if self._link is None:
            self.connect(port, mode, owner)
        elif self._owner != owner or self._session_id is not None:
            raise RuntimeError("a live capture is running: one at a time (the suit has one "
                               "radio link)")
        return self.record(subject_id)

    def _rel_s(self, t_s: float, data: list[Any]) -> float | None:
        """Device time ``t_s`` (the live clock) in seconds from the capture's origin; None
        until the origin is known (a recording's first journal frame is not read yet)."""
        journal = self._zero_from  # (stop may clear it meanwhile)
        if journal is not None:  # a recording started: find its first frame
            from hardware.capture import first_data_timestamp_us

            raw = first_data_timestamp_us(journal, mode=self._mode,  # type: ignore[arg-type]
                                          max_bytes=ZERO_SEARCH_BYTES)
            newest = data[-1] if data else None
            if newest is None:
                return None
            if raw is None:
                if _size(journal) <= ZERO_SEARCH_BYTES:
                    return None  # its first frame is not in yet
                raw = data[0].timestamp_us  # nothing decodable at its start: near enough
            behind = (newest.timestamp_us - raw) % (1 << 32)  # how long ago it came
            if behind >= 1 << 31:  # the journal is ahead of the frames fused so far
                return None
            self._zero_us = (newest.time_unwrapped_us or newest.timestamp_us) - behind
            self._zero_from = None
        if self._zero_us is None:
            if not data:
                return None
            self._zero_us = float(data[0].time_unwrapped_us or data[0].timestamp_us)
        return t_s - self._zero_us * 1e-6

    def _consume(self) -> None:
        assert self._link is not None and self._fusion is not None
        link, fusion = self._link, self._fusion
        tick = self._snapshot.tick
        last_health = time.monotonic()
        while not self._stop.is_set():
            frames = link.read_frames(timeout=0.05)
            if not frames:
                # no data: the link's health still changes (unplugged, reconnecting) and must
                # reach the page rather than the last "open" seen
                if time.monotonic() - last_health > 0.25:
                    last_health = time.monotonic()
                    self._snapshot = replace(self._snapshot, link=self._link_health(link),
                                             session_id=self._session_id,
                                             recording=self._session_id is not None)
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
                state = fusion.push(frames)
            except Exception:  # a bad chunk must not end the capture; the journal has it
                log.exception("live fusion failed on a chunk")
                continue
            tick += 1
            # the session first: once it is set, its origin is the journal's (record sets
            # that before the session), so no state of it is timed from the connection's
            session_id = self._session_id
            rel = self._rel_s(state.time_s, data) if np.isfinite(state.time_s) else None
            self._snapshot = LiveSnapshot(
                tick=tick, session_id=session_id,
                time_s=rel,
                sensors={k: _floats(v) for k, v in state.sensor_quat.items()},
                segments={k: _floats(v) for k, v in state.segment_quat.items()},
                joints={k: _floats(v) for k, v in state.joint_angles_deg.items()},
                link=self._link_health(link),
                frames=self._frames, last_seq=data[-1].seq if data else self._snapshot.last_seq,
                mag_disturbed=list(state.magnetically_disturbed),
                hinge_knees={k: _floats(v) for k, v in state.hinge_knee_angles_deg.items()},
                gyro_saturated=list(state.gyro_saturated),
                gyro_range_dps=None if fusion.config is None
                else int(fusion.config.gyro_range_dps),
                connected=True, recording=session_id is not None, link_id=self._link_id)

    def _link_health(self, link: SerialLink | None = None) -> dict[str, Any]:
        link = link or self._link
        assert link is not None
        stats = link.stats()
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
            out["modules"][seg]["calibration_source"] = (
                None if cal is None else self._calibration_source.get(sig.module, "stored"))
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
        self._calibrations[record.module] = record  # the next recording's session uses it
        self._calibration_source[record.module] = "figure-eight"
        return record

    def cancel_calibration(self) -> None:
        self._calibration_capture = None

    def stop(self, *, disconnect: bool = True, session_id: str | None = None) -> str | None:
        """End the recording (its journal becomes the stored session, its analysis queued)
        and, with ``disconnect``, close the link. The session recorded, or None if only
        connected. ``session_id``: stop only that recording (RuntimeError if another or none
        runs: a page's Stop must not end a later one)."""
        with self._lock:
            if self._link is None:
                raise RuntimeError("no live capture is running")
            if session_id is not None and session_id != self._session_id:
                raise RuntimeError(f"session {session_id} is not being recorded")
            session_id, self._session_id = self._session_id, None
            if session_id is not None:
                self._link.end_capture()
                self._zero_from = None
            if disconnect:
                self._stop.set()
                if self._thread is not None:
                    self._thread.join(timeout=5)
                self._link.stop()
                self._link = self._fusion = self._thread = None
                self._owner = self._port = None
                self._calibration_capture = None
                # nothing of the closed link is shown as if it were open
                self._snapshot = LiveSnapshot(self._snapshot.tick + 1, None, None,
                                              link_id=self._link_id)
        if session_id is not None:
            with self.st.db.session() as s:
                sess = s.get(Session, session_id)
                if sess is not None:
                    sess.state = "finalising"
            finalise_journal(self.st, session_id, final_state=None)
        return session_id


#: how far into a journal its first data frame is looked for (its time origin)
ZERO_SEARCH_BYTES = 16 * 1024


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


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
    from app.importers.errors import NoFramesError
    from app.ingest import store_recording

    path = _journal(st, session_id)
    sidecar = path.with_name(path.name + ".json")
    try:
        recording = import_capture(path.read_bytes(), filename=path.name,
                                   sidecar=sidecar.read_bytes() if sidecar.exists() else None)
    except Exception as e:  # nothing decodable: keep the journal, say why
        size = path.stat().st_size
        # fewer bytes than the radio carries in a second: a Record stopped too soon (no whole
        # frame yet, or none of the configuration frames the device sends once a second)
        why = (f"live recording: stopped before a second of frames arrived ({size} bytes): "
               "too short to analyse, the analysis needs at least 1 s of samples (what "
               "arrived is kept)") if isinstance(e, NoFramesError) and \
            size < UART_BYTES_PER_S else f"live journal: {e}"
        with st.db.session() as s:
            sess = s.get(Session, session_id)
            if sess is not None:
                sess.state = final_state or "failed"
                sess.error = why
        return False
    recording = _from_zero(recording)
    store_recording(st, session_id, recording, source="live")
    with st.db.session() as s:
        s.add(Artifact(session_id=session_id, kind="upload",
                       relpath=f"{session_id}/{JOURNAL_NAME}",
                       sha256=sha256_file(path), size_bytes=path.stat().st_size))
        sess = s.get(Session, session_id)
        if sess is not None:
            sess.device_config = recording.metadata.get("device_config")
            sess.import_report = {**(sess.import_report or {}), "device_time_zero_s":
                                  recording.metadata["device_time_zero_s"]}
            if final_state is not None:
                sess.state = final_state
                sess.updated_at = utcnow()
    if final_state is None:
        too_short = _not_analysable(recording)
        if too_short is None:
            st.jobs.submit(session_id)
        else:  # kept whole (journal and recording), but no analysis bound to fail is queued
            with st.db.session() as s:
                sess = s.get(Session, session_id)
                if sess is not None:
                    sess.state, sess.error = "failed", f"live recording: {too_short}"
                    sess.updated_at = utcnow()
    return True


def _not_analysable(recording: Any) -> str | None:
    """Why the analysis could make nothing of a live recording (a Record pressed and stopped
    at once: under a second), as an upload of it would be refused; None if it can."""
    from app.importers.errors import ImportFormatError
    from app.importers.viability import check_analysable

    try:
        check_analysable(recording, JOURNAL_NAME)
    except ImportFormatError as e:
        return str(e)
    return None


def _from_zero(recording: Any) -> Any:
    """The journal's recording timed from its first frame, as the live view and its markers
    are: the session starts at 0, not at the device clock (which runs from when the suit was
    switched on — the emulator's from the server's start). The device time of that first frame
    is kept as ``device_time_zero_s``."""
    return on_session_clock(recording, min(float(sig.time_s[0])
                                           for sig in recording.modules.values()))


def on_session_clock(recording: Any, device_time_zero_s: float) -> Any:
    """``recording`` (device clock) on a live session's clock, whose 0 is the device time
    ``device_time_zero_s`` (also how a full-rate device recording attached to it lines up)."""
    modules = {seg: replace(sig, time_s=sig.time_s - device_time_zero_s)
               for seg, sig in recording.modules.items()}
    return replace(recording, modules=modules, metadata={
        **recording.metadata, "device_time_zero_s": device_time_zero_s})


def recover_journal(st: Any, session_id: str) -> bool:
    """A capture the server did not live to stop: keep every flushed frame, ``interrupted``."""
    if not _journal(st, session_id).exists():
        return False
    return finalise_journal(st, session_id, final_state="interrupted")
