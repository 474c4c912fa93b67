"""What the page shows of the fusion's own judgement, in a real browser (Debian's Chromium,
headless, against a real server): which numbers a clinician may trust.

- The real neura-walk set uploaded through the page with its mapping: the left shank, whose
  magnetometer heading the body contradicts, is named in the header and in its tooltips; no
  joint-angle point the page draws lies outside its joint's physiological range and the knee
  axes stay sensible; the Agreement panel lists the Xsens filter's per-sensor heading offsets.
- A crafted recording that does leave the range: the synthetic walk's CSV with the left shank
  module slipped on the leg (turned 80° about its mediolateral axis at 6 s, as a strap that
  gives way does): its knee reads down to −70° (hyperextension). Those samples are not drawn
  as the line but as × at the range's edge, the y axis is not stretched, the readout flags
  the number, the header counts the time.
- The OpenSense walk (acc + Xsens orientation, no gyroscope) through the page with its
  myIMUMappings.xml: joint angles drawn, and every fusion row says "not applicable".

The browser, its flags, the CSP/JavaScript-error watch and the sign-in are test_browser's, the
mapping helpers test_mapping_browser's (imported, not copied).
"""

from __future__ import annotations

import dataclasses
import re
import time
from collections.abc import Iterator
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _server import ServerProcess
from playwright.sync_api import Browser, Page, expect
from test_browser import (
    _shot,
    _wait_points,
    as_admin,
    watched_page,
)
from test_mapping_browser import ANALYSIS_S, NEURA, NEURA_MAP, SHARED, choose, map_sensors

from fusion.physiology import PHYSIOLOGICAL_RANGE_DEG

OPENSENSE = SHARED / "xsens-opensim" / "opensense-walk"
SLIP_DEG = 80.0  # the left shank module turned on the leg, about its mediolateral axis
SLIP_AT_S = 6.0

pytestmark = pytest.mark.skipif(len(NEURA) != 7, reason="../shared/data/neura-walk missing")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = ServerProcess(tmp_path_factory.mktemp("fusion-page") / "data").start()
    yield srv
    srv.stop()


@pytest.fixture
def page(browser: Browser, server: ServerProcess) -> Iterator[Page]:
    with watched_page(browser, signed_in=as_admin(server)) as pg:
        yield pg


def open_uploaded(page: Page) -> str:
    """Wait for the upload card's analysis, open the session; its id."""
    link = page.locator("#upload-open")
    expect(link).to_be_visible(timeout=ANALYSIS_S * 1000)
    href = link.get_attribute("href") or ""
    link.click()
    expect(page.locator("#session-state")).to_contain_text("ready", timeout=60_000)
    return href.rsplit("/", 1)[-1]


#: every trace of the joint plots: joint, its column (line traces), whether it is the
#: out-of-range markers, its y values, and the plot's y range
PLOTTED = """els => els.map(e => ({joint: e.dataset.joint, yrange: e.layout.yaxis.range,
    autorange: e.layout.yaxis.autorange, traces: (e.data || []).map(t => ({name: t.name,
    column: t.meta && t.meta.column, outside: Boolean(t.meta && t.meta.outside),
    range: t.meta && t.meta.range, y: t.y, custom: t.customdata || null,
    hover: t.hovertemplate}))}))"""


def plotted(page: Page) -> list[dict[str, Any]]:
    _wait_points(page, ".joint-plot", 6)
    return list(page.eval_on_selector_all(".joint-plot", PLOTTED))


def limit(joint: str, column: str) -> tuple[float, float]:
    return PHYSIOLOGICAL_RANGE_DEG[joint.rsplit("_", 1)[-1]][column]


def assert_nothing_impossible_drawn(plots: list[dict[str, Any]]) -> None:
    """No line point outside its joint's range; markers only at the range's edges; every
    y axis fixed around what is drawn (within the joint's widest range plus a margin)."""
    for p in plots:
        j = p["joint"]
        lines = [t for t in p["traces"] if not t["outside"]]
        assert lines and all(t["column"] for t in lines), (j, [t["name"] for t in lines])
        for t in lines:
            lo, hi = limit(j, t["column"])
            ys = np.array([v for v in t["y"] if v is not None], dtype=float)
            assert ys.size, (j, t["name"])
            assert lo <= ys.min() and ys.max() <= hi, (j, t["name"], ys.min(), ys.max())
        for t in p["traces"]:
            if t["outside"]:
                assert set(t["y"]) <= set(t["range"]), (j, t["name"], set(t["y"]))
        widest = PHYSIOLOGICAL_RANGE_DEG[j.rsplit("_", 1)[-1]].values()
        low, high = min(lo for lo, _ in widest), max(hi for _, hi in widest)
        y0, y1 = p["yrange"]
        assert p["autorange"] is False and low - 15 <= y0 < y1 <= high + 15, (j, p["yrange"])


def test_the_real_walk_names_the_contradicted_shank_and_draws_no_impossible_angle(
        page: Page, server: ServerProcess, shots: Path) -> None:
    page.goto(server.url + "/#/")
    choose(page, NEURA)
    map_sensors(page, NEURA_MAP)
    page.click("#upload-mapped")
    sid = open_uploaded(page)
    detail = page.context.request.get(f"{server.url}/api/sessions/{sid}").json()
    check = detail["quality"]["left_shank"]["heading_check"]
    assert check["replaced"] and check["reference"] == "left_thigh"
    by = abs(check["deviation_deg"]["left_thigh"])

    summary = page.locator("#quality-summary")
    named = (f"Left shank: magnetometer heading contradicts the body by {by:.0f}° (knee) — "
             "joints use the constraint heading from the left thigh")
    expect(summary.locator('.heading-contradicted[data-segment="left_shank"]')).to_have_text(
        f"⚠ {named}")
    expect(summary).to_contain_text("Left foot: magnetometer heading contradicts the body")
    expect(summary).not_to_contain_text("Right shank: magnetometer")
    # the analysis notes, in the header's details too
    page.click("#analysis-details summary")
    notes = page.locator("#analysis-notes li")
    expect(notes.filter(has_text="Left shank (M3): its magnetometer heading contradicts")) \
        .to_have_count(1)
    # the header counts what left its range, as the API's flags say
    flagged = [(j, a, f) for m, js in detail["range_flags"].items() for j, per in js.items()
               for a, f in per.items() if f["outside_share"] > 0
               and not (m == "constraint_knee_angles" and a == "flexion")]
    rng = page.locator("#range-summary")
    if flagged:
        for j, a, _ in flagged[:3]:
            expect(rng).to_contain_text(f"{j.replace('_', ' ').capitalize()} "
                                        f"{a.replace('_', ' ')}")
    else:
        expect(rng).to_have_text("✓ joint angles: within their physiological ranges")

    plots = plotted(page)
    assert_nothing_impossible_drawn(plots)
    for p in plots:  # the knees: a sensible axis (its rotation reaches −38° on this walk)
        if p["joint"].endswith("knee"):
            y0, y1 = p["yrange"]
            assert y0 >= -60 and y1 <= 160, p["yrange"]
    page.click("#analysis-details summary")  # closed again: the plots get their room
    _shot(page, shots, "fusion-neura-overview")

    # the module's own tooltip names it too (Segments row, Agreement table)
    page.click("#tab-segments")
    mark = page.locator(".euler-grid .row-head", has_text="Left shank").locator(".warn")
    expect(mark).to_have_attribute("title", re.compile(re.escape(named)))
    page.click("#tab-agreement")
    offsets = page.locator("#heading-offsets")
    expect(offsets).to_contain_text("The Xsens filter has its own heading reference: each "
                                    "sensor's constant heading offset to ours was removed for "
                                    "the segment agreement")
    expect(offsets).to_contain_text("the joint agreement compares the Xsens filter's joint "
                                    "angles as they are")
    for seg, sg in detail_agreement(page, server, sid)["segments"].items():
        off = sg["heading_offset_deg"]
        want = f"{'−' if off < 0 else ''}{abs(off):.1f}°"
        expect(offsets.locator(f'[data-segment="{seg}"]')).to_contain_text(want)
    _shot(page, shots, "fusion-neura-agreement")


def detail_agreement(page: Page, server: ServerProcess, sid: str) -> dict[str, Any]:
    r = page.context.request.get(f"{server.url}/api/sessions/{sid}/agreement")
    assert r.ok, r.text()
    return dict(r.json()["agreement"])


@cache
def slipped_shank_csv() -> bytes:
    """The synthetic walk with the left shank module turned by ``SLIP_DEG`` about its own y
    axis (the limb mount's mediolateral axis, fusion/synthetic/mounting.py) from
    ``SLIP_AT_S`` on: gyro, accelerometer, magnetometer and the DMP reference alike."""
    from app.importers.csv_format import recording_to_csv
    from fusion import synthetic
    from fusion.rotations import quat_conjugate, quat_from_rotvec, quat_multiply, rotate

    rec = synthetic.walk(seed=0, profile="clean").recording
    m = rec.modules["left_shank"]
    after = m.time_s >= SLIP_AT_S
    turn = np.broadcast_to(quat_from_rotvec([0.0, np.deg2rad(SLIP_DEG), 0.0]),
                           (int(after.sum()), 4))
    changed: dict[str, np.ndarray] = {}
    for name in ("gyr_rad_s", "acc_m_s2", "mag"):
        v = np.array(getattr(m, name))
        v[after] = rotate(quat_conjugate(turn), v[after])
        changed[name] = v
    ref = np.array(m.ref_quat)
    ref[after] = quat_multiply(ref[after], turn)
    modules = {**rec.modules, "left_shank": dataclasses.replace(m, **changed, ref_quat=ref)}
    return recording_to_csv(dataclasses.replace(rec, modules=modules)).encode()


def test_a_knee_outside_its_range_is_marked_not_drawn_and_flagged(
        page: Page, server: ServerProcess, shots: Path) -> None:
    page.goto(server.url + "/#/")
    expect(page.locator("#session-table")).to_be_visible()
    page.set_input_files("#upload-input", files=[{"name": "slipped-shank.csv",
                                                  "mimeType": "text/csv",
                                                  "buffer": slipped_shank_csv()}])
    sid = open_uploaded(page)
    detail = page.context.request.get(f"{server.url}/api/sessions/{sid}").json()
    knee = detail["range_flags"]["joint_angles"]["left_knee"]["flexion"]
    assert knee["outside_share"] > 0.1 and knee["worst_deg"] < -50, knee

    plots = plotted(page)
    assert_nothing_impossible_drawn(plots)
    left = next(p for p in plots if p["joint"] == "left_knee")
    marks = [t for t in left["traces"] if t["outside"] and t["name"] == "Left knee flexion: "
             "outside the physiological range"]
    assert len(marks) == 1 and set(marks[0]["y"]) == {-15}, marks
    assert min(marks[0]["custom"]) < -50  # the real values, for the hover
    assert "outside the physiological range (−15…150°): not a measurement to trust" \
        in marks[0]["hover"]
    y0, y1 = left["yrange"]
    assert -30 <= y0 <= -15 and y1 <= 160, left["yrange"]  # not stretched to −70°
    # the hover says so, where a × is
    box = page.locator('.joint-plot[data-joint="left_knee"]').bounding_box()
    assert box
    i = len(marks[0]["custom"]) // 2  # one × in the middle of the walk
    t_mark = float(page.eval_on_selector(
        '.joint-plot[data-joint="left_knee"]', "(e, i) => e.data.find(t => t.meta && "
        "t.meta.outside && t.name.startsWith('Left knee flexion')).x[i]", i))
    xpix = page.eval_on_selector('.joint-plot[data-joint="left_knee"]',
                                 "(e, t) => e._fullLayout.xaxis.l2p(t) + e._fullLayout._size.l",
                                 t_mark)
    ypix = page.eval_on_selector('.joint-plot[data-joint="left_knee"]',
                                 "e => e._fullLayout.yaxis.l2p(-15) + e._fullLayout._size.t")
    page.mouse.move(box["x"] + xpix, box["y"] + ypix)
    _shot(page, shots, "fusion-out-of-range-hover")
    expect(page.locator('.joint-plot[data-joint="left_knee"] .hoverlayer')).to_contain_text(
        "outside the physiological range", timeout=5_000)

    # the header counts the time outside
    share = knee["outside_share"] * 100
    expect(page.locator("#range-summary")).to_contain_text(
        f"Left knee flexion outside its range {share:.0f} % of the time")
    # the readout at the cursor: the number, flagged beside it
    scrubber = page.locator("#scrubber")
    scrubber.evaluate("(el, v) => { el.value = v; "
                      "el.dispatchEvent(new Event('input', {bubbles: true})); }", t_mark)
    cell = page.locator('#readout td[data-joint="left_knee"][data-column="flexion"]')
    expect(cell.locator(".outside-flag")).to_have_attribute(
        "title", "outside the physiological range (−15…150°): not a measurement to trust")
    assert float(cell.inner_text().split()[0].replace("−", "-")) < -15
    expect(page.locator('#readout td[data-joint="right_knee"] .outside-flag')).to_have_count(0)
    _shot(page, shots, "fusion-out-of-range")


def test_the_opensense_walk_shows_joint_angles_and_not_applicable_fusion_rows(
        page: Page, server: ServerProcess, shots: Path) -> None:
    paths = sorted(OPENSENSE.iterdir())
    if len(paths) != 9:
        pytest.skip(f"{OPENSENSE} missing")
    page.goto(server.url + "/#/")
    expect(page.locator("#session-table")).to_be_visible()
    page.set_input_files("#upload-input", files=[str(p) for p in paths])
    selects = page.locator("#upload-mapping select")
    expect(selects).to_have_count(8, timeout=30_000)
    # offered from myIMUMappings.xml: seven on the suit's segments, the torso left out
    deadline = time.monotonic() + 10
    while "" in (values := selects.evaluate_all("els => els.map(e => e.value)")):
        assert time.monotonic() < deadline, values
        time.sleep(0.1)
    assert values.count("ignore") == 1
    page.click("#upload-mapped")
    open_uploaded(page)
    plots = plotted(page)
    assert_nothing_impossible_drawn(plots)
    na = "not applicable — orientation from the Xsens filter as recorded"
    page.click("#tab-segments")
    expect(page.locator(".euler-grid .not-applicable")).to_have_count(7)
    expect(page.locator(".euler-grid .not-applicable").first).to_have_text(f"algorithm: {na}")
    expect(page.locator(".segments .line-key")).to_contain_text(
        "Xsens filter as recorded (no gyroscope: no fusion)")
    expect(page.locator("#reference-key")).to_have_count(0)  # nothing is compared
    _shot(page, shots, "fusion-opensense-segments")
    page.click("#tab-agreement")
    expect(page.locator("#rmse-table td.not-applicable")).to_have_count(7 * 3 + 6 * 3)
    expect(page.locator("#rmse-table td.not-applicable").first).to_have_text(na)
    expect(page.locator("#rmse-table")).not_to_contain_text("not computable")
    expect(page.locator("#agreement-reference")).to_contain_text(f"Every module: {na}")
    _shot(page, shots, "fusion-opensense-agreement")
