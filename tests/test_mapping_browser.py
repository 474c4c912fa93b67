"""The sensor → segment mapping in a real browser (Debian's Chromium, headless, against a real
server): the seven neura-walk files plus two Xsens files of another recording chosen in the
upload card, the seven mapped to their segments and the extras left out (their PacketCounters
do not overlap the walk's: leaving them out matters), uploaded and analysed; the session page
lists device → segment with the files, the left-out files and the importer's warnings, and
names the reference (the Xsens filter); two sensors on one segment are refused before anything
is sent, and nothing is stored; the mapping changed on the session page re-analyses it (the
pelvis and thighs left out: "ready · no joint angles", amber, on the page and in the list).

The browser, its flags, the Content-Security-Policy and JavaScript-error watch and the sign-in
are test_browser's (imported, not copied).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _server import ServerProcess
from playwright.sync_api import Browser, Page, expect
from test_browser import _shot, as_admin, watched_page

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
NEURA = sorted((SHARED / "neura-walk" / "imu").glob("S02-Trial-Walk-1-000_*.txt"))
EXTRAS = [SHARED / "xsens-opensim" / f"MT_012005D6_031-000_{d}.txt"
          for d in ("00B421AF", "00B42263")]
WITHHELD_NO_PELVIS = ("no pelvis module: the body's heading must then come from the legs' "
                      "flexion axes, which need a thigh and its shank walking — joint angles "
                      "not computed")
NEURA_MAP = {"00B40B91": "pelvis", "00B40C45": "left_thigh", "00B40C3C": "right_thigh",
             "00B40C44": "left_shank", "00B40C47": "right_shank", "00B40C55": "left_foot",
             "00B40C48": "right_foot"}
ANALYSIS_S = 180  # two cores shared with other work: an analysis of the walk takes seconds

pytestmark = pytest.mark.skipif(len(NEURA) != 7 or not all(p.exists() for p in EXTRAS),
                                reason="../shared/data/neura-walk or xsens-opensim missing")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = ServerProcess(tmp_path_factory.mktemp("mapping-browser") / "data").start()
    yield srv
    srv.stop()


@pytest.fixture
def page(browser: Browser, server: ServerProcess) -> Iterator[Page]:
    with watched_page(browser, signed_in=as_admin(server)) as pg:
        yield pg


def choose(page: Page, files: list[Path]) -> None:
    expect(page.locator("#session-table")).to_be_visible()
    page.set_input_files("#upload-input", files=[str(p) for p in files])
    expect(page.locator("#upload-mapping")).to_be_visible(timeout=30_000)
    expect(page.locator("#upload-mapping select")).to_have_count(
        len({p.stem[-8:] for p in files}))


def map_sensors(page: Page, mapping: dict[str, str]) -> None:
    for dev, seg in mapping.items():
        page.select_option(f'#upload-mapping select[data-device="{dev}"]', seg)


def sessions_of(page: Page, srv: ServerProcess) -> list[dict[str, Any]]:
    r = page.context.request.get(f"{srv.url}/api/sessions")
    assert r.ok, r.text()
    return list(r.json())


def test_two_sensors_on_one_segment_are_refused_before_anything_is_sent(
        page: Page, server: ServerProcess, shots: Path) -> None:
    posts: list[str] = []
    page.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
    page.goto(server.url + "/#/")
    choose(page, NEURA)
    # a fresh account, no XML: nothing is offered, and nothing is sent until each is chosen
    assert page.eval_on_selector_all("#upload-mapping select", "els => els.map(e => e.value)") \
        == [""] * 7
    page.click("#upload-mapped")
    expect(page.locator("#upload-mapping-problem")).to_contain_text('"leave out", for 00B40B91')
    map_sensors(page, {**NEURA_MAP, "00B40C44": "left_thigh"})  # the shank's sensor on the thigh
    expect(page.locator("#upload-mapping select.conflict")).to_have_count(2)
    page.click("#upload-mapped")
    problem = page.locator("#upload-mapping-problem")
    expect(problem).to_contain_text("Two sensors on one segment — left thigh: 00B40C44 and "
                                    "00B40C45")
    expect(problem).to_contain_text("Nothing was uploaded")
    expect(page.locator("#upload-status")).to_have_text("Nothing was uploaded: correct the "
                                                        "mapping above.")
    _shot(page, shots, "mapping-refused")
    assert not [u for u in posts if u.endswith("/api/sessions")], posts  # only inspections
    assert sessions_of(page, server) == []


def test_the_page_maps_the_walk_leaves_the_extras_out_and_the_session_shows_it(
        page: Page, server: ServerProcess, shots: Path) -> None:
    page.goto(server.url + "/#/")
    choose(page, NEURA + EXTRAS)
    map_sensors(page, {**NEURA_MAP, **{p.stem[-8:]: "ignore" for p in EXTRAS}})
    expect(page.locator("#upload-mapping select.conflict")).to_have_count(0)
    _shot(page, shots, "mapping-chosen")
    page.click("#upload-mapped")
    expect(page.locator("#upload-mapping")).to_be_hidden()
    expect(page.locator("#upload-open")).to_be_visible(timeout=ANALYSIS_S * 1000)
    [stored] = sessions_of(page, server)
    page.click("#upload-open")

    expect(page.locator("#session-state")).to_have_text("ready", timeout=60_000)
    expect(page.locator("#reference-name")).to_have_text("reference: Xsens filter")
    page.click("#import-details summary")
    rows = page.locator("#import-sensors tbody tr")
    expect(rows).to_have_count(7)
    for dev, seg in NEURA_MAP.items():
        row = page.locator(f'#import-sensors tr[data-segment="{seg}"]')
        expect(row).to_have_attribute("data-device", dev)
        expect(row).to_contain_text(f"S02-Trial-Walk-1-000_{dev}.txt")
    ignored = page.locator("#import-ignored tbody tr")
    expect(ignored).to_have_count(2)
    for p in EXTRAS:
        expect(page.locator(f'#import-ignored tr[data-device="{p.stem[-8:]}"]')).to_contain_text(
            f"{p.name}")
    expect(ignored.first).to_contain_text("left out")
    detail = page.context.request.get(f"{server.url}/api/sessions/{stored['id']}").json()
    warnings = detail["import_report"]["warnings"]
    if warnings:  # the importer's words, on the page (not only in the API)
        expect(page.locator("#import-warnings li")).to_have_text(warnings)
    _shot(page, shots, "mapping-session")
    # the reference by its name on the other panels too
    page.click("#tab-segments")
    expect(page.locator("#reference-key")).to_contain_text("Xsens filter")
    page.click("#tab-agreement")
    expect(page.locator("#agreement-reference")).to_contain_text(
        "Reference: the Xsens filter through the same alignment")

    # the mapping changed here: two on one segment is refused and changes nothing …
    expect(page.locator("#import-details")).to_have_attribute("open", "")  # still open
    page.click("#remap-open")
    expect(page.locator("#remap select")).to_have_count(9)
    assert page.input_value('#remap select[data-device="00B421AF"]') == "ignore"
    page.select_option('#remap select[data-device="00B40C48"]', "left_foot")
    page.click("#remap-apply")
    expect(page.locator("#remap-problem")).to_contain_text(
        "Two sensors on one segment — left foot: 00B40C48 and 00B40C55")
    # … the pelvis and thighs left out (shanks and feet cannot say where the body's right is)
    # is analysed again, the same session: ready, but no joint angles
    page.select_option('#remap select[data-device="00B40C48"]', "right_foot")
    for device in ("00B40B91", "00B40C45", "00B40C3C"):
        page.select_option(f'#remap select[data-device="{device}"]', "ignore")
    page.click("#remap-apply")
    state = page.locator("#session-state")
    expect(state).to_have_text("ready · no joint angles", timeout=ANALYSIS_S * 1000)
    expect(state).to_have_attribute("title", WITHHELD_NO_PELVIS)
    expect(page.locator("#withheld-note")).to_contain_text("no pelvis module")
    expect(page.locator("#range-summary")).to_have_count(0)  # no joint angles: nothing judged
    assert page.url.split("#")[1].startswith(f"/session/{stored['id']}")
    page.click("#import-details summary")
    expect(page.locator('#import-ignored tr[data-device="00B40B91"]')).to_contain_text("left out")
    _shot(page, shots, "mapping-withheld")
    page.goto(server.url + "/#/")
    badge = page.locator(f'#session-table tr[data-session="{stored["id"]}"] .badge')
    expect(badge).to_have_text("ready · no joint angles")
    expect(badge).to_have_class("badge state-withheld")
    expect(badge).to_have_attribute("title", WITHHELD_NO_PELVIS)
    assert [s["id"] for s in sessions_of(page, server)] == [stored["id"]]


def test_a_recording_without_a_reference_says_so(page: Page, server: ServerProcess) -> None:
    csv = ("time_s,M1_gyr_x_rad_s,M1_gyr_y_rad_s,M1_gyr_z_rad_s,M1_acc_x_m_s2,M1_acc_y_m_s2,"
           "M1_acc_z_m_s2\n" + "".join(f"{k / 100},0,0,0,0,0,9.81\n" for k in range(400)))
    page.goto(server.url + "/#/")
    expect(page.locator("#session-table")).to_be_visible()
    page.set_input_files("#upload-input", files=[{"name": "pelvis-only.csv",
                                                  "mimeType": "text/csv",
                                                  "buffer": csv.encode()}])
    expect(page.locator("#upload-mapping")).to_be_hidden()  # not Xsens: no mapping asked
    page.click("#upload-open", timeout=ANALYSIS_S * 1000)
    expect(page.locator("#reference-name")).to_have_text("reference: none in this recording",
                                                         timeout=60_000)
    page.click("#tab-segments")
    expect(page.locator("#reference-key")).to_have_text("no reference in this recording")
    page.click("#tab-agreement")
    expect(page.locator("#agreement-reference")).to_contain_text(
        "This recording has no reference: there is nothing to compare with.")
