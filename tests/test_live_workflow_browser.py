"""The live workflow as a new user meets it (issue 15, finding 11), in Debian's Chromium
against ``gaitdash serve --emulator``: connect → the pre-recording check passes on the emulated
patient's stand → calibration where needed (the emulated modules bring their own) → record →
stop, in that order on the page, ending in a session with joint angles and the 3D view whose
clock starts at 0:00; the link bar tells the truth after Stop and after Disconnect; a
recording whose page was closed is in the list as recording, with Stop.

Every wait is for a condition (the page's or the server's state), never for a time: the
emulated patient's walk is followed by the recording's own clock. Fixtures and helpers are
test_browser's (imported, not copied).
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from _server import ServerProcess, wait_ready
from playwright.sync_api import Browser, Page, expect
from test_browser import (
    _shot,
    _wait_points,
    as_admin,
    watched_page,
)

#: the emulated protocol from the recording's start: 2 s of stand, ten steps, the alignment
#: step, 3 s of stand — it has walked and stood again by then (the recording's own clock)
WALKED_S = 16.0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = ServerProcess(tmp_path_factory.mktemp("live-workflow") / "data",
                        args=["--emulator"]).start()
    yield srv
    srv.stop()


def _status(srv: ServerProcess) -> dict[str, Any]:
    with srv.client() as c:
        return dict(c.get("/api/live/status").json())


def _until_recorded(srv: ServerProcess, seconds: float, timeout_s: float = 120) -> None:
    """Until the running recording's clock has reached ``seconds``."""
    deadline = time.monotonic() + timeout_s
    while (_status(srv).get("time_s") or 0.0) < seconds:
        assert time.monotonic() < deadline, f"the recording never reached {seconds} s"
        time.sleep(0.25)


def _steps(page: Page) -> dict[str, str]:
    return dict(page.eval_on_selector_all(
        "#live-steps li", "els => els.map(e => [e.dataset.step, e.dataset.state])"))


def _connect_and_pass_the_check(page: Page) -> None:
    expect(page.locator("#live-link")).to_contain_text("not connected")
    expect(page.locator("#live-record")).to_be_disabled()
    page.click("#live-connect")
    expect(page.locator("#live-ready")).to_have_text("ready to record", timeout=60_000)


def test_connect_check_calibrate_record_stop_ends_in_a_session_with_joint_angles(
        browser: Browser, server: ServerProcess, shots: Path) -> None:
    srv = server
    with watched_page(browser, signed_in=as_admin(srv)) as page:
        page.goto(f"{srv.url}/#/live")
        # 1. nothing connected: the bar says so and shows no rates; Record waits
        expect(page.locator("#live-steps li[data-step=connect]")).to_have_attribute(
            "data-state", "current")
        expect(page.locator("#live-frames")).to_have_text("frames/s —")
        # 2. connect: the pre-recording check runs and passes on the patient's stand, before
        # anything is recorded
        _connect_and_pass_the_check(page)
        rows = page.locator(".check-table tbody tr")
        expect(rows).to_have_count(7)
        for k in range(7):
            expect(rows.nth(k).locator("td").nth(1)).to_have_text("still")
            expect(rows.nth(k).locator("td").nth(4)).to_have_text("ok")  # calibrated
        expect(page.locator("#live-problems")).to_have_text("No problems found.")
        expect(page.locator("#live-recording")).to_have_text("not recording")
        with srv.client() as c:
            assert c.get("/api/sessions").json() == [], "recorded before the check"
        # 3. calibration where needed: the emulated modules' own figure-eights — none needed
        expect(page.locator("#calibration-guidance")).to_be_hidden()
        assert _steps(page) == {"connect": "done", "check": "done", "calibrate": "done",
                                "record": "current", "stop": "todo"}
        _shot(page, shots, "live-workflow-checked")
        # 4. record: the model follows the patient, the plots run on the recording's clock
        expect(page.locator("#live-record")).to_be_enabled()
        page.fill("#live-subject", "WF-B1")
        page.click("#live-record")
        expect(page.locator("#live-stop")).to_be_visible()
        expect(page.locator("#live-recording")).to_have_text("● recording")
        expect(page.frame_locator("#viewer-frame").locator("canvas").first).to_be_visible(
            timeout=60_000)
        _until_recorded(srv, WALKED_S)
        plotted = np.array(page.evaluate(
            "() => document.querySelector('.live-plot[data-joint=left_knee]').data[0].x"),
            dtype=float)
        now = float(_status(srv)["time_s"])
        assert plotted.size and plotted.min() >= 0 and plotted.max() <= now + 1, (
            "the live time axis is not the recording's", plotted.min(), plotted.max(), now)
        assert _steps(page)["record"] == "current" and _steps(page)["stop"] == "current"
        _shot(page, shots, "live-workflow-recording")
        # 5. stop: saved; the suit stays connected for the next trial and the bar says so
        page.click("#live-stop")
        expect(page.locator("#live-session-link")).to_be_visible(timeout=60_000)
        expect(page.locator("#live-recording")).to_have_text("not recording")
        expect(page.locator("#live-link .link-state")).to_have_text("LINK OK")
        expect(page.locator("#live-steps li[data-step=stop]")).to_have_attribute(
            "data-state", "done")
        status = _status(srv)
        assert status["connected"] and not status["recording"]
        # … and after Disconnect it shows no link and no rates: not the last ones seen
        page.click("#live-disconnect")
        expect(page.locator("#live-link .link-state")).to_have_text("not connected")
        expect(page.locator("#live-frames")).to_have_text("frames/s —")
        assert not _status(srv)["connected"]
        _shot(page, shots, "live-workflow-stopped")

        # the session: joint angles and the 3D view, as an upload's, its clock from 0:00
        sid = str(page.get_attribute("#live-session-link", "href")).rsplit("/", 1)[-1]
        page.click("#live-session-link")
        expect(page.locator(".session-header #session-state")).to_have_text(
            "ready", timeout=120_000)  # not "ready · no joint angles"
        _wait_points(page, ".joint-plot", 6)
        expect(page.frame_locator("#viewer-frame").locator("canvas").first).to_be_visible(
            timeout=60_000)
        expect(page.locator("#time-readout")).to_have_text(
            re.compile(r"^0:00\.00 / 0:[1-5]\d\.\d\d$"))
        _shot(page, shots, "live-workflow-session")
    with srv.client() as c:
        detail = c.get(f"/api/sessions/{sid}").json()
        assert detail["subject_code"] == "WF-B1" and detail["withheld"] == {}
        assert detail["timeline"]["t0"] == 0.0
        joints = c.get(f"/api/sessions/{sid}/series", params={"kind": "joints"}).json()
        knee = np.array(joints["series"]["right_knee"]["values"]["flexion"], dtype=float)
        assert np.all(np.isfinite(knee)) and knee.max() > 40  # the walk's swing


def test_a_recording_whose_page_was_closed_is_listed_as_recording_with_stop(
        browser: Browser, server: ServerProcess, shots: Path) -> None:
    srv = server
    with watched_page(browser, signed_in=as_admin(srv)) as page:
        page.goto(f"{srv.url}/#/live")
        _connect_and_pass_the_check(page)
        page.click("#live-record")
        expect(page.locator("#live-stop")).to_be_visible()
        sid = _status(srv)["session_id"]
        assert sid
    # the page is closed (its browser context too): the recording runs on at the server
    assert _status(srv)["recording"]
    with watched_page(browser, signed_in=as_admin(srv)) as page:
        page.goto(f"{srv.url}/#/")
        row = page.locator(f"#session-table tr[data-session='{sid}']")
        expect(row.locator(".badge")).to_have_text("recording", timeout=20_000)
        stop = row.locator("button.stop-recording")
        expect(stop).to_be_visible()
        _shot(page, shots, "sessions-recording-row")
        _until_recorded(srv, 2.0)  # a recording of some length: under 1 s is not analysed
        stop.click()
        expect(row.locator(".badge")).to_have_text(
            re.compile(r"^(finalising|analysing|ready)"), timeout=60_000)
        expect(row.locator("button.stop-recording")).to_have_count(0)
    assert not _status(srv)["connected"]
    with srv.client() as c:
        assert wait_ready(c, sid)["state"] == "ready"


def test_a_colleague_sees_no_stop_on_anothers_recording(browser: Browser,
                                                        server: ServerProcess) -> None:
    """The list's Stop is the recording's owner's: a colleague it is shared with sees the
    row as recording, without Stop (the server would refuse it: 403)."""
    srv = server
    password, token = srv.add_user("colleague-wf")
    with srv.client() as c:
        assert c.post("/api/subjects", json={"code": "WF-SHARED"}).status_code == 201
        assert c.post("/api/grants", json={"subject_code": "WF-SHARED",
                                           "grantee": "colleague-wf"}).status_code == 201
        sid = c.post("/api/live/start", json={"subject_code": "WF-SHARED"}).json()["session_id"]
    try:
        with watched_page(browser, signed_in=(srv.url, "colleague-wf", password)) as page:
            page.goto(f"{srv.url}/#/")
            row = page.locator(f"#session-table tr[data-session='{sid}']")
            expect(row.locator(".badge")).to_have_text("recording", timeout=20_000)
            expect(row.locator("button.stop-recording")).to_have_count(0)
        refused = httpx.post(f"{srv.url}/api/live/stop", json={"session_id": sid},
                             headers={"Authorization": f"Bearer {token}"}, timeout=30)
        assert refused.status_code == 403
    finally:
        with srv.client() as c:
            c.post("/api/live/stop")
