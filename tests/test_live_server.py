"""Live capture end to end: emulator (a real pty) → server → two signed-in WebSocket clients,
one slow (a handshake without a valid credential is refused); then SIGKILL mid-capture,
restart, and the interrupted session holds every flushed frame."""

from __future__ import annotations

import asyncio
import itertools
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import websockets
from _server import ServerProcess, live_check_until

from app.importers.session_format import import_session

DISPLAY_HZ = 20
SLOW_S = 0.4  # the slow client's pause before each acknowledgement
SLOW_ROUNDS = 6


async def _fast(url: str, headers: dict[str, str], enough: asyncio.Event
                ) -> list[tuple[float, dict[str, Any]]]:
    """Acknowledge each message at once until ``enough`` is set and ingestion has gone on
    meanwhile (more frames fused than in the first message): (receipt time, message)."""
    got: list[tuple[float, dict[str, Any]]] = []

    def done() -> bool:
        return enough.is_set() and got[-1][1]["frames"] > got[0][1]["frames"]

    async with websockets.connect(url, additional_headers=headers) as ws:
        while not got or not done():
            msg = json.loads(await ws.recv())
            got.append((time.monotonic(), msg))
            await ws.send("ack")
    return got


async def _slow(url: str, headers: dict[str, str], rounds: int
                ) -> tuple[list[dict[str, Any]], list[float]]:
    """A client on a slow link or a busy tablet: after each message it waits ``SLOW_S`` before
    acknowledging, and nothing may arrive meanwhile (one message in flight). The messages and
    the times the acknowledgements were sent."""
    got: list[dict[str, Any]] = []
    acked: list[float] = []
    async with websockets.connect(url, additional_headers=headers) as ws:
        for _ in range(rounds):
            got.append(json.loads(await ws.recv()))
            try:
                extra = await asyncio.wait_for(ws.recv(), SLOW_S)
            except TimeoutError:
                pass
            else:
                raise AssertionError(f"a second message before the acknowledgement: {extra}")
            acked.append(time.monotonic())
            await ws.send("ack")
    return got, acked


async def _refused(url: str, headers: dict[str, str]) -> int:
    """The HTTP status of a WebSocket handshake that must be refused (101 if it was not)."""
    try:
        async with websockets.connect(url, additional_headers=headers):
            return 101
    except websockets.InvalidStatus as e:
        return int(e.response.status_code)


async def _two_clients(base: str, headers: dict[str, str]
                       ) -> tuple[list[tuple[float, dict[str, Any]]], list[dict[str, Any]],
                                  list[float]]:
    """A fast and a slow client side by side, until the slow one has done its rounds and the
    fast one has seen ingestion go on (bounded: 120 s)."""
    url = f"{base}/api/live/ws?display_hz={DISPLAY_HZ}"
    enough = asyncio.Event()
    fast_task = asyncio.create_task(_fast(url, headers, enough))
    try:
        slow, acked = await asyncio.wait_for(_slow(url, headers, SLOW_ROUNDS), 120)
    finally:
        enough.set()
    fast = await asyncio.wait_for(fast_task, 120)
    return fast, slow, acked


def wait_check(c: httpx.Client, until: Callable[[dict[str, Any]], bool],
               timeout_s: float = 90.0) -> dict[str, Any]:
    """Poll the pre-recording check until ``until(check)`` holds: that check (bounded)."""
    deadline = time.monotonic() + timeout_s
    check: dict[str, Any] = {}
    while time.monotonic() < deadline:
        r = c.get("/api/live/check")
        assert r.status_code == 200, r.text
        check = r.json()
        if until(check):
            return check
        time.sleep(0.2)
    raise AssertionError(f"the check never showed it: {check}")


def wait_frames(c: httpx.Client, n: int, timeout_s: float = 60.0) -> int:
    """Poll the live status until ``n`` frames were fused (bounded)."""
    deadline = time.monotonic() + timeout_s
    frames = 0
    while time.monotonic() < deadline:
        frames = c.get("/api/live/status").json()["frames"]
        if frames >= n:
            return int(frames)
        time.sleep(0.1)
    raise AssertionError(f"only {frames} live frames within {timeout_s} s")


def test_live_capture_two_clients_then_kill_and_recover(tmp_path: Path) -> None:
    srv = ServerProcess(tmp_path / "data", args=["--emulator"])
    srv.start()
    try:
        with srv.client() as c:
            r = c.post("/api/live/start", json={"subject_code": "LIVE-1"})
            assert r.status_code == 201, r.text
            sid = r.json()["session_id"]
            assert c.post("/api/live/start", json={}).status_code == 409  # one at a time
            fast_timed, slow, acked = asyncio.run(_two_clients(srv.ws_url, srv.headers))
            fast = [m for _, m in fast_timed]
            ws_url = f"{srv.ws_url}/api/live/ws?display_hz={DISPLAY_HZ}"
            for refused in ({}, {"Authorization": "Bearer not-a-token"}):  # no sign-in
                assert asyncio.run(_refused(ws_url, refused)) == 403, refused
            # The protocol, which holds however busy the machine is (how many display ticks
            # a client gets in a given time is the machine's speed, not the protocol's):
            # in order, each client's display ticks strictly increase
            ticks = [m["display_tick"] for m in fast]
            assert len(ticks) >= 2 and all(b > a for a, b in itertools.pairwise(ticks))
            slow_ticks = [m["display_tick"] for m in slow]
            assert all(b > a for a, b in itertools.pairwise(slow_ticks))
            # one in flight: nothing reached the slow client before it acknowledged (in
            # _slow), so after each pause it skipped the ticks of that pause, no backlog
            assert all(b - a >= SLOW_S * DISPLAY_HZ for a, b in itertools.pairwise(slow_ticks))
            # the newest state: what the slow client got after acknowledging is no older than
            # anything the fast client had received before that acknowledgement (the fused
            # state's tick is the server's; display ticks count per connection)
            for msg, t_ack in zip(slow[1:], acked, strict=False):
                before = [m["tick"] for t, m in fast_timed if t < t_ack]
                assert msg["tick"] >= max(before, default=0), (msg["tick"], before[-3:])
            assert fast[-1]["frames"] > fast[0]["frames"]  # ingestion went on
            assert fast[-1]["link"]["state"] == "open"
            status = c.get("/api/live/status").json()
            frames_before_kill = status["frames"]
            assert c.get(f"/api/sessions/{sid}").json()["state"] == "recording"
        srv.kill()  # SIGKILL mid-capture
        journal = srv.data_dir / "artifacts" / sid / "live.cap"
        assert journal.stat().st_size > 0
        srv.start()
        with srv.client() as c:
            detail = c.get(f"/api/sessions/{sid}").json()
            assert detail["state"] == "interrupted", detail
            blob = c.get(f"/api/sessions/{sid}/export/session")
            assert blob.status_code == 200
            rec, _ = import_session(blob.content)
            n = rec.modules["pelvis"].n_samples
            assert n >= frames_before_kill  # every frame seen live is in the journal
            raw = c.get(f"/api/sessions/{sid}/export/raw")
            assert raw.status_code == 200 and len(raw.content) == journal.stat().st_size
    finally:
        srv.stop()


def test_live_stop_makes_an_analysed_session(tmp_path: Path) -> None:
    from fusion import synthetic

    with ServerProcess(tmp_path / "data", args=["--emulator"]) as srv, srv.client() as c:
        # the emulator's modules are the synthetic lab's seed 0: calibrate them as a clinic would
        for code, rec in synthetic.suit_calibrations(0, "clean").items():
            assert c.put(f"/api/modules/{code}/calibration", json=rec.to_dict()).status_code \
                == 200
        sid = c.post("/api/live/start", json={}).json()["session_id"]
        # the emulated subject walks a loop (stand, ten steps, stand), started with the server:
        # the check is for a subject standing, so wait for the stand, wherever the loop is
        check = wait_check(c, lambda ch: len(ch["modules"]) == 7
                           and all(m["still"] for m in ch["modules"].values()))
        assert set(check["modules"]) == {"pelvis", "left_thigh", "left_shank", "left_foot",
                                         "right_thigh", "right_shank", "right_foot"}
        assert all(abs(m["gravity_m_s2"] - 9.81) < 0.5 for m in check["modules"].values())
        assert not [p for p in check["problems"] if "gravity" in p], check["problems"]
        assert check["link"]["state"] == "open" and isinstance(check["problems"], list)
        assert all(m["field_check"] == [] for m in check["modules"].values())  # same field
        # a recording of some length: one under a second is kept but not analysed (the
        # check can pass on the first few frames of a stand)
        deadline = time.monotonic() + 120
        while (c.get("/api/live/status").json().get("time_s") or 0.0) < 2.0:
            assert time.monotonic() < deadline, "the recording never reached 2 s"
            time.sleep(0.1)
        assert c.post("/api/live/stop").json()["session_id"] == sid
        assert c.get("/api/live/check").status_code == 409
        assert c.post("/api/live/stop").status_code == 409
        from _server import wait_ready

        detail = wait_ready(c, sid)
        assert detail["state"] == "ready", (detail.get("error"), detail)
        assert c.get(f"/api/sessions/{sid}/series", params={"kind": "euler"}).status_code == 200


def test_a_device_full_rate_recording_attaches_to_its_live_session(tmp_path: Path) -> None:
    from _server import wait_ready

    from fusion import synthetic
    from hardware.device import default_config, device_stream
    from hardware.frames import FrameType
    from hardware.protocol import encode_frame

    with ServerProcess(tmp_path / "data", args=["--emulator"]) as srv, srv.client() as c:
        sid = c.post("/api/live/start", json={}).json()["session_id"]
        wait_frames(c, 80)
        c.post("/api/live/stop")
        assert wait_ready(c, sid)["state"] == "ready"
        rec = synthetic.walk(seed=0, profile="clean").recording
        raw = b"".join(encode_frame(f) for f in device_stream(
            rec, default_config("at", stream_type=FrameType.RAW), loop=False))
        live_rate = b"".join(encode_frame(f) for f in device_stream(
            rec, default_config("at"), loop=False))
        r = c.post(f"/api/sessions/{sid}/attach", files=[("file", ("live.cap", live_rate))])
        assert r.status_code == 422 and r.json()["error"]["code"] == "not_full_rate"
        other = b"".join(encode_frame(f) for f in device_stream(
            rec, default_config("at", stream_type=FrameType.RAW, device_id=7), loop=False))
        r = c.post(f"/api/sessions/{sid}/attach", files=[("file", ("other.bin", other))])
        assert r.status_code == 422 and r.json()["error"]["code"] == "other_device"
        r = c.post(f"/api/sessions/{sid}/attach", files=[("file", ("sd-card.bin", raw))])
        assert r.status_code == 202, r.text
        assert wait_ready(c, sid)["state"] == "ready"
        series = c.get(f"/api/sessions/{sid}/series", params={"kind": "euler",
                                                               "max_points": 100000}).json()
        n = len(series["series"]["pelvis"]["time_s"])
        assert n == rec.modules["pelvis"].n_samples  # the 200 Hz samples, not the 40 Hz ones


def test_guided_figure_eight_calibration_through_the_live_link(tmp_path: Path) -> None:
    """One module turned through a figure-eight (the synthetic lab's, played by an emulator
    on a pty): progress reaches "enough", finishing stores the module's record, and the
    check reports it; without a capture, or on a still module, the errors say what to do."""
    from fusion.synthetic.protocols import figure_eight
    from hardware.emulator import Emulator

    emu = Emulator(mode="at", recording=figure_eight(0, "M3").recording,
                   link=tmp_path / "fig8.tty", register=False)
    emu.start()
    try:
        with ServerProcess(tmp_path / "data", args=["--serial-port", emu.path]) as srv, \
                srv.client() as c:
            assert c.post("/api/live/calibration", json={"module": "M3"}).status_code == 409
            assert c.post("/api/live/start", json={}).status_code == 201
            assert c.get("/api/live/calibration").status_code == 409  # none started
            assert c.post("/api/live/calibration", json={"module": "M9"}).status_code == 422
            check = wait_check(c, lambda ch: "left_shank" in ch["modules"])
            assert check["modules"]["left_shank"]["calibration"] == "missing"
            assert c.post("/api/live/calibration", json={"module": "M3"}).status_code == 201
            busy = c.post("/api/live/calibration", json={"module": "M4"})  # a second tab
            assert busy.status_code == 409 and "M3" in busy.json()["error"]["message"]
            deadline = time.monotonic() + 60
            progress = c.get("/api/live/calibration").json()
            while not progress["enough"]:
                assert time.monotonic() < deadline, progress
                time.sleep(0.5)
                progress = c.get("/api/live/calibration").json()
            assert progress["octants_covered"] == 8 and progress["module"] == "M3"
            done = c.post("/api/live/calibration/finish")
            assert done.status_code == 200, done.text
            assert done.json()["coverage"] >= 0.9 and done.json()["residual"] < 0.05
            modules = {m["module_code"]: m for m in c.get("/api/modules").json()}
            assert modules["M3"]["calibration"]["source"] == "figure-eight capture"
            assert c.post("/api/live/calibration/finish").status_code == 409  # it ended
            c.post("/api/live/stop")
    finally:
        emu.stop()


def test_the_check_counts_a_clipping_gyro_apart_from_lost_frames(tmp_path: Path) -> None:
    """The paper's ±250 °/s suit walking: its shank frames all arrive (the check's share of
    frames received stays ≈ 100 %), and the clipping is reported on its own, not as lost
    frames; the pelvis never clips. (The check once counted clipped frames as missing: 60–84 %
    "received" on a suit that lost nothing.)"""
    from hardware.emulator import Emulator

    emu = Emulator(mode="at", link=tmp_path / "suit.tty", register=False,
                   profile="paper_hardware")
    check = live_check_until(
        tmp_path / "data", emu,
        lambda c: c["modules"].get("right_shank", {}).get("gyro_clipped", 0) > 0, 40)
    clipped = check["modules"]
    assert clipped["right_shank"]["present"] >= 0.95, clipped["right_shank"]
    assert clipped["pelvis"]["gyro_clipped"] == 0.0
    assert all(m["present"] >= 0.95 for m in clipped.values()), clipped
