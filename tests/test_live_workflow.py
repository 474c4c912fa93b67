"""The live workflow of issue 15, finding 11, through the API of a real server on the
emulated suit (``serve --emulator``): connect → the pre-recording check (it passes on the
emulated patient's stand, with the emulated modules' own calibrations) → record → stop.

Before, the one call started recording at once (the check came after), the check could not
pass (the emulator walked on from the server's start; no calibrations), the session's clock
was the device's (the server's uptime), the link's last rates were shown after Stop.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from _server import GAITDASH, ServerProcess, wait_ready

MODULES = [f"M{i}" for i in range(1, 8)]


def _until(get: Any, cond: Any, timeout_s: float, what: str) -> Any:
    """Poll ``get()`` until ``cond(value)``: the value (AssertionError with the last one)."""
    deadline = time.monotonic() + timeout_s
    value = get()
    while not cond(value):
        assert time.monotonic() < deadline, f"{what}: {value}"
        time.sleep(0.25)
        value = get()
    return value


def _status(c: httpx.Client) -> dict[str, Any]:
    return dict(c.get("/api/live/status").json())


def test_connect_check_record_stop_in_that_order(tmp_path: Path) -> None:
    with ServerProcess(tmp_path / "data", args=["--emulator"]) as srv, srv.client() as c:
        r = c.post("/api/live/connect", json={})
        assert r.status_code == 201, r.text
        port = r.json()["port"]
        assert c.post("/api/live/connect", json={}).status_code == 409  # one link
        assert c.post("/api/live/marker", json={}).status_code == 409  # nothing recorded
        check = _until(lambda: c.get("/api/live/check").json(), lambda x: x.get("ready"), 60,
                       "the pre-recording check never passed on the emulated patient")
        assert {m["module"] for m in check["modules"].values()} == set(MODULES)
        assert all(m["still"] and m["calibration"] == "ok"
                   and m["calibration_source"] == "emulator" for m in check["modules"].values())
        assert c.get("/api/sessions").json() == []  # the check ran before anything is stored
        st = _status(c)
        assert st["connected"] and not st["recording"] and st["mine"]

        sid = c.post("/api/live/record", json={"subject_code": "WF-1"}).json()["session_id"]
        assert c.post("/api/live/record", json={}).status_code == 409  # one at a time
        assert [s["state"] for s in c.get("/api/sessions").json()] == ["recording"]
        st = _until(lambda: _status(c), lambda x: x["session_id"] == sid
                    and x["time_s"] is not None, 30, "no frame recorded")
        assert st["recording"] and 0 <= st["time_s"] < 5  # the recording's clock starts at 0
        # the emulated patient walks the protocol (ten steps, the alignment step, a stand)
        _until(lambda: _status(c), lambda x: (x["time_s"] or 0) > 4 and max(
            x["joints"].get("left_knee", [0])) > 30, 60, "the emulated patient never walked")
        marker = c.post("/api/live/marker", json={"label": "mid-walk"})
        assert marker.status_code == 201, marker.text
        t_marker = marker.json()["t_s"]
        _until(lambda: _status(c), lambda x: x["time_s"] > 16, 60, "the walk did not end")

        stopped = c.post("/api/live/stop", json={"keep_connected": True, "session_id": sid})
        assert stopped.json() == {"session_id": sid, "connected": True}, stopped.text
        st = _status(c)
        assert st["connected"] and not st["recording"] and st["session_id"] is None
        assert c.get("/api/live/check").status_code == 200  # ready for the next trial
        assert c.post("/api/live/stop", json={"session_id": sid}).status_code == 409
        gone = c.post("/api/live/stop", json={})  # disconnect
        assert gone.json() == {"session_id": None, "connected": False}
        st = _status(c)
        assert not st["connected"] and st["link"] == {} and st["frames"] == 0  # no stale link
        assert c.get("/api/live/check").status_code == 409

        detail = wait_ready(c, sid)
        assert detail["state"] == "ready" and detail["withheld"] == {}, detail
        assert detail["calibrated_modules"] == MODULES
        timeline = detail["timeline"]
        assert timeline["t0"] == 0.0 and 16 < timeline["t1"] < 40, timeline
        assert [e["t_s"] for e in timeline["events"]] == [t_marker]
        joints = c.get(f"/api/sessions/{sid}/series", params={"kind": "joints"}).json()
        knee = np.array(joints["series"]["left_knee"]["values"]["flexion"], dtype=float)
        assert np.all(np.isfinite(knee)) and np.nanmax(knee) > 40  # joint angles, walking
        assert c.post(f"/api/sessions/{sid}/viewer").status_code == 201  # and the 3D view
    # the log says who opened which port and when it was closed, besides the recording
    # (once only the recording was written: a port opened and closed left no trace)
    log = subprocess.run([str(GAITDASH), "data", "audit", "--data-dir", str(tmp_path / "data")],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    live = [line.split()[2:] for line in reversed(log.splitlines())
            if line.split()[2].startswith("live_")]
    assert [a[0] for a in live] == ["live_connect", "live_start", "live_stop",
                                    "live_disconnect"], log
    assert f"port={port}" in live[0] and live[1][1] == sid, live


def _stopped(c: httpx.Client, after_first_frame: bool) -> dict[str, Any]:
    """A recording stopped at once (``after_first_frame``: once its frames span 0.1 s, so
    whole frames are in the journal whatever frame the start and the stop cut)."""
    sid = c.post("/api/live/record", json={}).json()["session_id"]
    if after_first_frame:
        _until(lambda: _status(c), lambda x: x["session_id"] == sid
               and (x["time_s"] or 0.0) >= 0.1, 60, "no frame recorded")
    assert c.post("/api/live/stop", json={"keep_connected": True}).status_code == 200
    detail = wait_ready(c, sid)
    assert sid in {s["id"] for s in c.get("/api/sessions").json()}  # kept, whatever came
    if detail["state"] != "failed":
        # a busy machine let a second in: n samples cover n periods, so the last one's time
        # is one period (1/40 s at the live stream's rate) short of the 1 s the check needs
        assert detail["timeline"]["t1"] >= 1.0 - 1 / 40 - 1e-9, detail
    return detail


def test_a_recording_stopped_within_its_first_second_says_it_is_too_short(
        tmp_path: Path) -> None:
    """Record pressed and Stop once the first frame is in: the session is kept, and instead
    of an analysis bound to fail it says why — less than the 1 s of samples an upload needs
    (an upload of it is refused so). A busy machine may let a second of frames in before the
    stop: that recording is analysed as usual, and the short one is tried again."""
    with ServerProcess(tmp_path / "data", args=["--emulator"]) as srv, srv.client() as c:
        assert c.post("/api/live/connect", json={}).status_code == 201
        _until(lambda: _status(c), lambda x: x["frames"] > 0, 60, "no frame arrived")
        for _ in range(5):
            detail = _stopped(c, after_first_frame=True)
            if detail["state"] == "failed":
                break
        else:
            raise AssertionError("five recordings stopped at once all lasted a second")
        assert detail["error"].startswith("live recording: "), detail["error"]
        assert "the analysis needs at least 1 s" in detail["error"], detail["error"]
        assert detail["job"] is None, detail["job"]  # no analysis was queued
        c.post("/api/live/stop", json={})


def test_a_journal_without_a_whole_frame_says_so_not_that_it_is_no_capture(
        tmp_path: Path) -> None:
    """Stop before the first whole frame arrived: the journal holds a cut frame. It once said
    "no ASMS frames found: not a gaitdash capture or device recording" of our own file (or,
    with a few frames, "no configuration frame … capture at least one second after the device
    starts streaming"); now what a clinician did, with the bytes kept."""
    from fastapi.testclient import TestClient

    from app import accounts
    from app.db import Database, migrate
    from app.live import JOURNAL_NAME, finalise_journal
    from app.main import create_app
    from app.models import Session
    from app.settings import Settings
    from hardware.device import default_config, device_stream
    from hardware.protocol import encode_frame

    (tmp_path / "data").mkdir()
    settings = Settings(data_dir=tmp_path / "data", seed_demo=False)
    migrate(settings.database_url)
    db = Database(settings.database_url)
    owner = accounts.add_user(db, "clin", accounts.generate_password())
    db.dispose()
    frame = encode_frame(next(iter(device_stream(synthetic_recording(), default_config("at"),
                                                 loop=False))))
    with TestClient(create_app(settings)) as client:
        st = client.app.state.gaitdash  # type: ignore[attr-defined]
        with st.db.session() as s:
            sess = Session(owner=owner.id, state="recording", source_format="live",
                           source_filename="/dev/pts/x", import_report={"xbee_mode": "at"})
            s.add(sess)
            s.flush()
            sid = str(sess.id)
        journal = st.store.root / sid / JOURNAL_NAME
        journal.parent.mkdir(parents=True)
        journal.write_bytes(frame[: len(frame) // 2])  # the frame the stop cut
        assert finalise_journal(st, sid, final_state=None) is False
        with st.db.session() as s:
            sess = s.get(Session, sid)
            assert sess is not None and sess.state == "failed"
            half = len(frame) // 2
            assert sess.error == (f"live recording: stopped before a second of frames arrived "
                                  f"({half} bytes): too short to analyse, the analysis needs "
                                  "at least 1 s of samples (what arrived is kept)")
        assert journal.read_bytes() == frame[: len(frame) // 2]


def synthetic_recording() -> Any:
    from fusion import synthetic

    return synthetic.walk(seed=0, profile="clean").recording
