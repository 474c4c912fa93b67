"""The dashboard in a real browser: Debian's Chromium, headless, driven by Playwright, against a
real server (demo session + emulated suit) on 127.0.0.1.

Tried here: an upload through the file picker watched to 100 %; a corrupt file dropped on the
drop zone (clear error, the list unchanged); the session view's plots with real data (6 joint,
21 Euler with the DMP reference, 21 + 18 Bland–Altman panels, the RMSE table); the 3D view
connecting through the proxy, its picture changing when the scrubber moves; keyboard playback;
linked zoom; the live view showing the emulator's frames; signing in (the form: the server's
refusal in its words, then the page asked for), changing one's password, and the administrator's
Accounts page. Every page is signed in as a clinic browser is: the sign-in answer's cookie
(``context.request`` shares its cookies with the context's pages) and the CSRF token the page
learns from ``/api/auth/me``. Screenshots of every view at 1366×768 and 1920×1080 go to
``$GAITDASH_SCREENSHOTS`` (CI keeps them) or the test's temporary folder.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from _server import ServerProcess, synthetic_capture, wait_ready
from conftest import in_ci

from fusion import synthetic
from hardware.device import default_config, device_stream
from hardware.protocol import encode_frame

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
#: a closed network: no background fetches, no component updates, no first-run pages
CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run", "--disable-sync",
                 "--disable-quic"]
VIEWPORTS = {"1366x768": (1366, 768), "1920x1080": (1920, 1080)}

if not Path(CHROMIUM).exists():
    reason = "Debian's chromium is not installed (apt-get install chromium; .ci/run does)"
    if in_ci():
        pytest.fail(reason, pytrace=False)
    pytest.skip(reason, allow_module_level=True)

from playwright.sync_api import Browser, BrowserContext, Page, expect  # noqa: E402
from playwright.sync_api import Error as PlaywrightError  # noqa: E402

#: an assertion on the page waits up to 30 s for its condition (Playwright's default is 5 s:
#: a loaded 2-core machine can take longer to render a list it will render); the browser test
#: modules all import this one, so it holds for each of them
expect.set_options(timeout=30_000)


def screenshot_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    where = os.environ.get("GAITDASH_SCREENSHOTS")
    path = Path(where) if where else tmp_path_factory.mktemp("screenshots")
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServerProcess, str]]:
    srv = ServerProcess(tmp_path_factory.mktemp("browser") / "data", demo=True,
                        args=["--emulator"]).start()
    with srv.client() as c:
        demo = c.get("/api/sessions").json()[0]["id"]
        assert wait_ready(c, demo)["state"] == "ready"
    yield srv, demo
    srv.stop()


#: every frame (the page and viser's iframe) records what its Content-Security-Policy blocked
CSP_WATCH = """window.__csp = [];
document.addEventListener('securitypolicyviolation',
    (e) => window.__csp.push(`${e.violatedDirective} ${e.blockedURI}`));"""


def _known_viser_eval(error: Any) -> bool:
    """The one refusal the viser page's policy makes on purpose: its client eagerly builds an
    emscripten/embind module (the Gaussian-splat sorter, unused here) whose glue compiles
    invokers with ``Function(...)``. The policy allows no eval; the error is raised from that
    wasm start-up and nothing the 3D view draws depends on it (the scrubber test proves it)."""
    stack = getattr(error, "stack", "") or ""
    return "'unsafe-eval' is not an allowed source" in str(error) and "wasm://" in stack


def sign_in(context: BrowserContext, url: str, username: str, password: str) -> dict[str, Any]:
    """Sign the context's pages in as a browser does: the sign-in answer sets the HttpOnly
    cookie (``context.request`` shares the context's cookie jar); the page itself learns the
    CSRF token from ``/api/auth/me`` when it loads."""
    r = context.request.post(f"{url}/api/auth/login",
                             data={"username": username, "password": password})
    assert r.status == 200, r.text()
    me: dict[str, Any] = r.json()
    return me


@contextlib.contextmanager
def watched_page(browser: Browser, size: tuple[int, int] = (1366, 768),
                 signed_in: tuple[str, str, str] | None = None) -> Iterator[Page]:
    """A page in a fresh context (no cookies unless ``signed_in`` = (url, user, password))
    that fails the test on JavaScript errors and on anything the Content-Security-Policy
    blocked, in the page or viser's iframe."""
    context = browser.new_context(viewport={"width": size[0], "height": size[1]})
    context.add_init_script(CSP_WATCH)
    if signed_in:
        sign_in(context, *signed_in)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: None if _known_viser_eval(e) else errors.append(str(e)))
    try:
        yield pg
        blocked = [v for frame in pg.frames for v in _csp_of(frame)
                   if not ("/viser/" in frame.url and v.startswith("script-src eval"))]
    finally:
        context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"
    assert not blocked, f"the Content-Security-Policy blocked: {blocked}"


def _csp_of(frame: Any) -> list[str]:
    try:
        return list(frame.evaluate("window.__csp || []"))
    except PlaywrightError:  # a frame detached meanwhile (a 3D view closed)
        return []


def as_admin(srv: ServerProcess) -> tuple[str, str, str]:
    assert srv.username and srv.password
    return srv.url, srv.username, srv.password


@pytest.fixture
def page(browser: Browser, server: Any) -> Iterator[Page]:
    srv, _ = server
    with watched_page(browser, signed_in=as_admin(srv)) as pg:
        yield pg


def _capture(seed: int) -> bytes:
    rec = synthetic.walk(seed=seed, profile="clean").recording
    return b"".join(encode_frame(f) for f in device_stream(rec, default_config("at"),
                                                             loop=False))


def _points(page: Page, selector: str) -> list[int]:
    return [int(x or 0) for x in page.eval_on_selector_all(
        selector, "els => els.map(e => e.dataset.points)")]


def _wait_points(page: Page, selector: str, count: int, timeout_s: float = 60) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while True:
        pts = _points(page, selector)
        if len(pts) == count and all(p > 0 for p in pts):
            return pts
        assert time.monotonic() < deadline, f"{selector}: {pts}"
        time.sleep(0.2)


def _shot(page: Page, shots: Path, name: str) -> None:
    w, h = page.viewport_size["width"], page.viewport_size["height"]  # type: ignore[index]
    # viser warns about software WebGL (SwiftShader, this machine has no GPU): a toast over
    # the model that a clinic's browser does not show — closed for the picture
    closed = 0
    for frame in page.frames[1:]:
        for button in frame.locator("button.mantine-Notification-closeButton").all():
            with contextlib.suppress(PlaywrightError):
                button.dispatch_event("click")
                closed += 1
    if closed:
        page.wait_for_timeout(400)  # the toast slides out
    page.screenshot(path=str(shots / f"{name}-{w}x{h}.png"))


def _image(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    """The share of pixels that differ visibly between two pictures of the 3D view."""
    return float((np.abs(a - b).max(axis=2) > 40).mean())


def _drawn(img: np.ndarray) -> bool:
    """The body is in the picture: its segments are coloured (left blue, right red), the
    empty scene (background, grid) is grey."""
    return float((img.max(axis=2) - img.min(axis=2) > 80).mean()) > 0.01  # the body: ≈ 3 %


def _picture_until(shoot: Any, ok: Any, what: str, timeout_s: float = 60.0) -> np.ndarray:
    """Pictures every 0.3 s until ``ok(picture, previous)`` holds (the model has been posed
    and drawn however busy the machine is): that picture; AssertionError with ``what``."""
    deadline = time.monotonic() + timeout_s
    prev = shoot()
    while True:
        time.sleep(0.3)
        img = shoot()
        if ok(img, prev):
            return img  # type: ignore[no-any-return]
        assert time.monotonic() < deadline, what
        prev = img


def test_webgl_works_with_the_closed_network_flags(page: Page, server: Any) -> None:
    srv, _ = server
    page.goto(srv.url + "/")
    gl = page.evaluate("""() => {
        const gl = document.createElement('canvas').getContext('webgl2');
        if (!gl) return null;
        const info = gl.getExtension('WEBGL_debug_renderer_info');
        return info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : 'webgl2';
    }""")
    assert gl, "no WebGL 2 with these Chromium flags: the 3D view would be blank"
    print(f"\nWebGL renderer: {gl}")


def test_upload_progress_reaches_100_and_a_bad_drop_says_why(page: Page, server: Any,
                                                              shots: Path) -> None:
    srv, _ = server
    page.goto(srv.url + "/#/")
    expect(page.locator("#session-table")).to_be_visible()
    # the list is loaded (the table is drawn before its rows arrive: counted too early on a
    # loaded machine, it said 0)
    expect(page.locator("#sessions-status")).to_contain_text("session(s)")
    rows_before = page.locator("#session-table tbody tr").count()
    page.set_input_files("#upload-input", files=[{
        "name": "walk-seed7.cap", "mimeType": "application/octet-stream",
        "buffer": _capture(7)}])
    seen: list[int] = []
    deadline = time.monotonic() + 120
    while not seen or seen[-1] < 100:
        assert time.monotonic() < deadline, f"progress stuck: {seen[-10:]}"
        value = int(float(page.get_attribute("#upload-progress", "aria-valuenow") or 0))
        if not seen or value != seen[-1]:
            seen.append(value)
        time.sleep(0.03)
    assert seen == sorted(seen), f"the bar went backwards: {seen}"
    assert any(0 < v < 100 for v in seen), f"no intermediate progress shown: {seen}"
    expect(page.locator("#upload-open")).to_be_visible()
    _shot(page, shots, "upload-done")
    print(f"\nprogress values seen: {seen}")

    # a corrupt file dropped on the drop zone: the server's words, nothing else changes
    dt = page.evaluate_handle("""() => {
        const dt = new DataTransfer();
        dt.items.add(new File([new Uint8Array([0x47, 0x44, 0xff, 0x00, 0x13, 0x37])],
                              'garbled.cap'));
        return dt; }""")
    page.dispatch_event("#upload-drop", "drop", {"dataTransfer": dt})
    expect(page.locator("#upload-status")).to_contain_text("could not", timeout=30_000,
                                                           ignore_case=True)
    _shot(page, shots, "upload-bad-file")
    page.goto(srv.url + "/#/")
    expect(page.locator("#session-table tbody tr")).to_have_count(rows_before + 1,
                                                                   timeout=30_000)


def test_session_view_plots_have_data_and_the_3d_model_follows_the_scrubber(
        page: Page, server: Any, shots: Path) -> None:
    srv, demo = server
    page.goto(f"{srv.url}/#/session/{demo}")
    _wait_points(page, ".joint-plot", 6)
    # the knees also carry the magnetometer-free flexion (hinge constraint), with data
    hinge = page.eval_on_selector_all(".joint-plot", "els => els.map(e => [e.dataset.joint, "
                                      "(e.data || []).filter(t => t.name.endsWith('flexion, "
                                      "no magnetometer')).map(t => t.y.length)])")
    by_joint = dict(hinge)
    assert all(n > 100 for n in by_joint["left_knee"] + by_joint["right_knee"])
    assert len(by_joint["left_knee"]) == len(by_joint["right_knee"]) == 1
    assert not by_joint["left_hip"] and not by_joint["right_ankle"]
    # … and adduction / rotation with the shank's heading from the hinge
    hinge3d = dict(page.eval_on_selector_all(
        ".joint-plot", "els => els.map(e => [e.dataset.joint, (e.data || []).filter(t => "
        "t.name.endsWith('heading from the hinge')).map(t => [t.line.dash, t.y.length])])"))
    for knee in ("left_knee", "right_knee"):
        assert [d for d, _ in hinge3d[knee]] == ["dash", "dot"], hinge3d[knee]
        assert all(n > 100 for _, n in hinge3d[knee])
    assert not hinge3d["left_hip"] and not hinge3d["right_ankle"]
    # the extended filter judged every module's field: the header says so
    expect(page.locator("#quality-summary")).to_contain_text("magnetic field: undisturbed")
    expect(page.locator("#quality-summary")).to_contain_text("knee heading: agrees with the hinge")
    frame = page.frame_locator("#viewer-frame")
    expect(frame.locator("canvas").first).to_be_visible(timeout=30_000)
    scrubber = page.locator("#scrubber")
    viewer = page.locator("#viewer-frame")

    def shoot() -> np.ndarray:
        return _image(viewer.screenshot())

    def scrub_to(t: float) -> None:
        scrubber.evaluate("(el, v) => { el.value = v; "
                          "el.dispatchEvent(new Event('input', {bubbles: true})); }", t)

    def settled(img: np.ndarray, prev: np.ndarray) -> bool:
        return _changed(img, prev) == 0.0

    # each picture is taken once the view shows what is asked (polled, bounded), not after
    # a fixed wait that a busy machine may not honour
    scrub_to(1.0)
    at_still = _picture_until(
        shoot, lambda img, prev: _drawn(img) and settled(img, prev),
        "the 3D view never showed the body at 1 s")
    scrub_to(6.0)
    mid_swing = _picture_until(
        shoot, lambda img, prev: _changed(img, at_still) > 0.005 and settled(img, prev),
        "the model did not move when the scrubber moved")
    changed = _changed(at_still, mid_swing)
    scrub_to(1.0)
    again_still = _picture_until(
        shoot, lambda img, prev: _changed(img, at_still) < changed / 5 and settled(img, prev),
        "the same time did not give the same pose")
    print(f"\n3D view pixels changed by scrubbing 1 s → 6 s: {changed * 100:.2f} %; "
          f"back at 1 s vs first look: {_changed(at_still, again_still) * 100:.2f} %")
    # the layers: reference ghost, sensor axes, Eq. 11 trails — each changes the picture
    scrub_to(6.0)
    before = _picture_until(
        shoot, lambda img, prev: _changed(img, mid_swing) < changed / 5 and settled(img, prev),
        "the model did not return to 6 s")
    for toggle in ("#toggle-ghost", "#toggle-axes", "#toggle-trails"):
        page.check(toggle)
    _picture_until(shoot, lambda img, prev: _changed(img, before) > 0.002 and settled(img, prev),
                   "toggles had no effect")
    _shot(page, shots, "overview-layers")
    for toggle in ("#toggle-ghost", "#toggle-axes", "#toggle-trails"):
        page.uncheck(toggle)
    readout = page.locator("#readout").inner_text()
    assert "knee" in readout.lower() and any(ch.isdigit() for ch in readout)
    _shot(page, shots, "overview")


def test_segments_tab_has_21_euler_plots_with_the_reference(page: Page, server: Any,
                                                             shots: Path) -> None:
    srv, demo = server
    page.goto(f"{srv.url}/#/session/{demo}")
    page.click(".tab[data-tab=segments]")
    _wait_points(page, ".euler-plot", 21)
    traces = page.eval_on_selector_all(
        ".euler-plot", "els => els.map(e => (e.data || []).filter(t => "
        "(t.y || []).some(v => v !== null)).length)")
    assert all(n >= 2 for n in traces), f"algorithm and reference per plot: {traces}"
    cells = page.eval_on_selector_all(".euler-plot", "els => els.map(e => "
                                      "e.dataset.segment + '/' + e.dataset.axis)")
    assert len(set(cells)) == 21
    _shot(page, shots, "segments")

    # linked zoom: one plot's x range is every plot's
    page.evaluate("""() => { const el = document.querySelector('.euler-plot');
        Plotly.relayout(el, {'xaxis.range': [4, 6]}); }""")
    deadline = time.monotonic() + 30
    while True:  # the other plots follow when the page has handled the event
        ranges = page.eval_on_selector_all(
            ".euler-plot", "els => els.map(e => (e.layout.xaxis.range || []).map(Number))")
        if all(r == pytest.approx([4, 6], abs=1e-6) for r in ranges):
            break
        assert time.monotonic() < deadline, ranges[:3]
        page.wait_for_timeout(100)
    _shot(page, shots, "segments-zoomed")


def test_agreement_tab_has_bland_altman_panels_and_the_rmse_table(page: Page, server: Any,
                                                                   shots: Path) -> None:
    srv, demo = server
    page.goto(f"{srv.url}/#/session/{demo}")
    page.click(".tab[data-tab=agreement]")
    _wait_points(page, ".ba-plot[data-segment][data-axis]", 21)
    rows = page.locator("#rmse-table tbody tr").count()
    assert rows >= 21, rows
    text = page.locator("#rmse-table").inner_text().lower()
    assert "rmse" in text and "bias" in text
    _shot(page, shots, "agreement")


def test_keyboard_plays_and_pauses(page: Page, server: Any) -> None:
    srv, demo = server
    page.goto(f"{srv.url}/#/session/{demo}")
    _wait_points(page, ".joint-plot", 6)
    start = float(page.locator("#scrubber").input_value())
    page.locator("body").press("Space")
    deadline = time.monotonic() + 60  # playing: the cursor moves (however slow the machine)
    while float(page.locator("#scrubber").input_value()) <= start + 0.5:
        assert time.monotonic() < deadline, "Space did not start the playback"
        page.wait_for_timeout(100)
    page.locator("body").press("Space")
    paused = float(page.locator("#scrubber").input_value())
    page.wait_for_timeout(500)
    assert paused > start + 0.5, (start, paused)
    assert float(page.locator("#scrubber").input_value()) == pytest.approx(paused)
    page.locator("body").press("Shift+ArrowRight")
    assert float(page.locator("#scrubber").input_value()) == pytest.approx(paused + 1.0,
                                                                           abs=0.02)


def test_live_view_shows_frames_from_the_emulator(page: Page, server: Any,
                                                  shots: Path) -> None:
    srv, _ = server
    page.goto(f"{srv.url}/#/live")
    page.click("#live-connect")  # the check first (tests/test_live_workflow_browser.py) …
    expect(page.locator("#live-check")).to_contain_text("M7", timeout=30_000)
    expect(page.locator("#live-record")).to_be_enabled(timeout=60_000)
    page.click("#live-record")  # … then the recording, which the 3D view follows

    def frames_per_s() -> float:  # "frames/s 41.0"
        return float(page.locator("#live-frames").inner_text().split()[-1])

    def newest_plotted_s() -> float:
        return float(page.evaluate("() => { const d = document.querySelector('.live-plot')"
                                   ".data[0].x; return d.length ? d[d.length - 1] : -1; }"))

    expect(page.locator("#live-link")).to_contain_text("OK", timeout=20_000)
    # the bar tells the link's true rate: what the server measures (40 frames/s from the
    # emulator on an idle machine, fewer when a busy one delays the emulator), not a number
    # of its own — compared with the server, not with 40, so a loaded machine cannot fail it
    deadline = time.monotonic() + 60
    with srv.client() as c:
        while True:
            link = c.get("/api/live/status").json().get("link") or {}
            true_rate = float(link.get("frames_per_s") or 0.0)
            shown = frames_per_s()
            if true_rate > 0 and abs(shown - true_rate) <= max(5.0, 0.25 * true_rate):
                break
            assert time.monotonic() < deadline, f"frames/s shown {shown}, measured {true_rate}"
            page.wait_for_timeout(250)
    expect(page.frame_locator("#viewer-frame").locator("canvas").first).to_be_visible(
        timeout=30_000)
    deadline = time.monotonic() + 90  # the emulated subject's stand aligns the chain
    while max(_points(page, ".live-plot") or [0]) == 0:
        assert time.monotonic() < deadline, "no joint angles after a stand"
        page.wait_for_timeout(250)
    _shot(page, shots, "live")
    first = newest_plotted_s()
    deadline = time.monotonic() + 30
    while newest_plotted_s() <= first + 0.5:
        assert time.monotonic() < deadline, "the rolling plots do not advance"
        page.wait_for_timeout(250)
    # after a few seconds of walking the knees also get their hinge-heading lines (green),
    # the other joints never do
    for knee in ("left_knee", "right_knee"):
        expect(page.locator(f".live-plot[data-joint={knee}]")).to_have_attribute(
            "data-hinge-points", re.compile(r"^[1-9]\d*$"), timeout=30_000)
    assert page.evaluate("() => [...document.querySelectorAll('.live-plot')].map((p) => "
                         "p.data.length)") == [3, 3, 6, 6, 3, 3]
    expect(page.locator(".live-plot[data-joint=left_hip]")).not_to_have_attribute(
        "data-hinge-points", re.compile(".*"))
    page.click("#live-stop")
    expect(page.locator("#live-session-link")).to_be_visible(timeout=30_000)
    page.click("#live-disconnect")
    expect(page.locator("#live-link")).to_contain_text("not connected")


def test_the_sign_in_form_says_why_and_then_opens_the_page_asked_for(
        browser: Browser, server: Any, shots: Path) -> None:
    """Signed out, every page is the sign-in form; a wrong password is refused in the server's
    words; the right one lands where the address pointed (the list, or a session)."""
    srv, demo = server
    refusal = httpx.post(f"{srv.url}/api/auth/login", timeout=30,
                         json={"username": srv.username, "password": "not-the-password"})
    assert refusal.status_code == 401
    words = refusal.json()["error"]["message"]
    with watched_page(browser) as pg:
        pg.goto(srv.url + "/#/")
        expect(pg.locator("#signin-form")).to_be_visible()
        expect(pg.locator("#session-table")).to_have_count(0)
        for nav in ("sessions", "live", "accounts"):
            expect(pg.locator(f"[data-nav={nav}]")).to_be_hidden()
        pg.fill("#signin-user", srv.username or "")
        pg.fill("#signin-password", "not-the-password")
        pg.click("#signin-submit")
        expect(pg.locator("#signin-error")).to_have_text(words[0].upper() + words[1:])
        _shot(pg, shots, "sign-in-refused")
        pg.fill("#signin-password", srv.password or "")
        pg.click("#signin-submit")
        expect(pg.locator("#session-table tbody tr").first).to_be_visible()
        expect(pg.locator("#who")).to_have_text(f"{srv.username} · administrator")
        expect(pg.locator("[data-nav=accounts]")).to_be_visible()

        # signing out revokes the page's credential: the form again, and the cookie is gone
        pg.click("#sign-out")
        expect(pg.locator("#signin-notice")).to_contain_text("signed out")
        status = pg.evaluate("async () => (await fetch('/api/sessions')).status")
        assert status == 401
        # a session's address, signed out: after the sign-in the session opens, not the list
        pg.goto(f"{srv.url}/#/session/{demo}")
        pg.reload()
        expect(pg.locator("#signin-form")).to_be_visible()
        pg.fill("#signin-user", srv.username or "")
        pg.fill("#signin-password", srv.password or "")
        pg.press("#signin-password", "Enter")
        expect(pg.locator(".session-header h1")).to_contain_text("DEMO-001")
        assert pg.url.startswith(f"{srv.url}/#/session/{demo}")


def test_a_password_change_keeps_this_page_and_ends_the_other_sign_ins(
        browser: Browser, server: Any) -> None:
    """The Account page: a wrong current password is said so (and does not sign the page
    out); the change works with the page's CSRF token and ends the account's other sign-ins —
    another browser's page then says its sign-in has ended."""
    srv, _ = server
    password, token = srv.add_user("carla")
    new_password = "a-new-password-for-carla"
    other = browser.new_context()
    try:
        sign_in(other, srv.url, "carla", password)
        elsewhere = other.new_page()
        elsewhere.goto(srv.url + "/#/")
        expect(elsewhere.locator("#session-table")).to_be_visible()
        with watched_page(browser, signed_in=(srv.url, "carla", password)) as pg:
            pg.goto(srv.url + "/#/account")
            expect(pg.locator("#account-name")).to_have_text("carla")
            expect(pg.locator("[data-nav=accounts]")).to_be_hidden()  # not an administrator
            pg.fill("#password-current", "wrong-wrong-wrong")
            pg.fill("#password-new", new_password)
            pg.fill("#password-again", new_password)
            pg.click("#password-submit")
            expect(pg.locator("#password-status")).to_have_text("The current password is wrong.")
            pg.fill("#password-current", password)
            pg.fill("#password-new", new_password)
            pg.fill("#password-again", new_password)
            pg.click("#password-submit")
            expect(pg.locator("#password-status")).to_contain_text("Password changed")
            pg.goto(srv.url + "/#/")
            expect(pg.locator("#session-table")).to_be_visible()  # still signed in
        with srv.client(token) as c:  # the API token made with the old password
            assert c.get("/api/auth/me").status_code == 401
        elsewhere.evaluate("location.hash = '#/live'")  # any call now answers 401
        expect(elsewhere.locator("#signin-notice")).to_contain_text("Your sign-in has ended",
                                                                    timeout=10_000)
        expect(elsewhere.locator("#signin-form")).to_be_visible()
    finally:
        other.close()
    assert srv.token_for("carla", new_password)


def test_the_accounts_page_adds_an_account_and_disables_it(browser: Browser,
                                                            server: Any) -> None:
    srv, _ = server
    with watched_page(browser, signed_in=as_admin(srv)) as pg:
        pg.goto(srv.url + "/#/accounts")
        me = pg.locator(f"#accounts-table tr[data-user='{srv.username}']")
        expect(me.locator("button[data-action=disable]")).to_be_disabled()  # not oneself
        pg.fill("#account-new-name", "dora")
        pg.select_option("#account-new-role", "clinician")
        pg.click("#account-add")
        expect(pg.locator("#account-created")).to_contain_text("shown only now")
        generated = pg.input_value("#account-password")
        assert len(generated) >= 12
        assert srv.token_for("dora", generated)
        row = pg.locator("#accounts-table tr[data-user=dora]")
        expect(row).to_contain_text("active")
        row.locator("button[data-action=disable]").click()
        expect(row).to_contain_text("disabled")
        refused = httpx.post(f"{srv.url}/api/auth/login", timeout=30,
                             json={"username": "dora", "password": generated})
        assert refused.status_code == 401
        row.locator("button[data-action=enable]").click()
        expect(row).to_contain_text("active")
        # a second add of the same name: the server's refusal, in its words
        pg.fill("#account-new-name", "dora")
        pg.click("#account-add")
        expect(pg.locator("#account-add-status .error-text")).to_be_visible()
        expect(pg.locator("#account-password")).to_have_count(0)


@pytest.mark.parametrize("size", list(VIEWPORTS))
def test_screenshots_of_every_view(browser: Browser, server: Any, shots: Path,
                                   size: str) -> None:
    """For the eye (CI keeps them): every view at both screen sizes."""
    srv, demo = server
    w, h = VIEWPORTS[size]
    context = browser.new_context(viewport={"width": w, "height": h})
    page = context.new_page()
    try:
        page.goto(srv.url + "/#/")
        expect(page.locator("#signin-form")).to_be_visible()
        page.fill("#signin-user", srv.username or "")
        _shot(page, shots, "view-sign-in")
        sign_in(context, *as_admin(srv))
        page.reload()
        expect(page.locator("#session-table")).to_be_visible()
        page.wait_for_timeout(500)
        _shot(page, shots, "view-sessions")
        page.goto(f"{srv.url}/#/session/{demo}")
        _wait_points(page, ".joint-plot", 6)
        page.wait_for_timeout(2500)
        _shot(page, shots, "view-overview")
        for tab, selector, n in (("segments", ".euler-plot", 21),
                                 ("agreement", ".ba-plot[data-segment][data-axis]", 21)):
            page.click(f".tab[data-tab={tab}]")
            _wait_points(page, selector, n)
            _shot(page, shots, f"view-{tab}")
        page.click(".tab[data-tab=export]")
        page.wait_for_timeout(300)
        _shot(page, shots, "view-export")
        page.click(".tab[data-tab=share]")
        page.fill("#share-label", f"screenshot {size}")
        page.click("#share-create")
        expect(page.locator("#share-url")).to_be_visible()
        page.wait_for_timeout(300)
        _shot(page, shots, "view-share")
        url = page.input_value("#share-url")
        page.goto(f"{srv.url}/#/accounts")
        expect(page.locator("#accounts-table tbody tr").first).to_be_visible()
        page.fill("#account-new-name", f"shot-{size}")
        page.click("#account-add")
        expect(page.locator("#account-password")).to_be_visible()
        _shot(page, shots, "view-accounts")
        page.goto(f"{srv.url}/#/account")
        expect(page.locator("#password-form")).to_be_visible()
        _shot(page, shots, "view-account")

        reviewer = browser.new_context(viewport={"width": w, "height": h})
        try:
            rp = reviewer.new_page()
            rp.goto(url)
            _wait_points(rp, ".joint-plot", 6)
            expect(rp.frame_locator("#viewer-frame").locator("canvas").first).to_be_visible(
                timeout=30_000)
            rp.wait_for_timeout(2500)
            _shot(rp, shots, "view-reviewer")
            rp.evaluate("location.hash = '#/'")
            expect(rp.locator("#review-only")).to_be_visible()
            _shot(rp, shots, "view-reviewer-refused")
            rp.evaluate(f"location.hash = '#/session/{demo}'")
            _wait_points(rp, ".joint-plot", 6)
            page.goto(f"{srv.url}/#/session/{demo}/share")
            page.locator("#share-links tbody tr", has_text=f"screenshot {size}").locator(
                "button[data-action=revoke]").click()
            expect(rp.locator("#signin-notice")).to_be_visible(timeout=10_000)
            _shot(rp, shots, "view-reviewer-ended")
        finally:
            reviewer.close()
    finally:
        context.close()


@contextlib.contextmanager
def _live_page_on_an_emulated_suit(browser: Browser, tmp_path: Path,
                                   prepare: Callable[[ServerProcess], None] | None = None,
                                   **emulator: Any) -> Iterator[tuple[Page, Any]]:
    """A server whose live source is an emulated suit on a pty, and a signed-in page on its
    Live view, connected: (page, emulator). ``prepare(server)`` runs before the sign-in."""
    from hardware.emulator import Emulator

    emu = Emulator(mode="at", link=tmp_path / "suit.tty", register=False, **emulator)
    emu.start()
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    page = context.new_page()
    try:
        with ServerProcess(tmp_path / "data", args=["--serial-port", emu.path]) as srv:
            if prepare is not None:
                prepare(srv)
            sign_in(context, *as_admin(srv))
            page.goto(f"{srv.url}/#/live")
            page.click("#live-connect")
            yield page, emu
            page.click("#live-disconnect")
    finally:
        context.close()
        emu.stop()


def test_a_dropped_link_is_shown_not_hidden(browser: Browser, tmp_path: Path,
                                            shots: Path) -> None:
    """The suit's radio goes away mid-capture (the emulator's pty closes): the live view says
    LINK LOST in red; when the suit comes back the link recovers by itself."""
    from hardware.emulator import Emulator

    with _live_page_on_an_emulated_suit(browser, tmp_path) as (page, emu):
        expect(page.locator("#live-link")).to_contain_text("LINK OK", timeout=20_000)
        emu.stop()
        expect(page.locator("#live-link")).to_contain_text("LINK LOST", timeout=15_000)
        colour = page.locator("#live-link").evaluate(
            "el => getComputedStyle(el).backgroundColor")
        _shot(page, shots, "live-link-lost")
        back = Emulator(mode="at", link=tmp_path / "suit.tty", register=False)
        back.start()
        try:
            expect(page.locator("#live-link")).to_contain_text("LINK OK", timeout=30_000)
        finally:
            back.stop()
    r, g, b = (int(x) for x in colour[colour.index("(") + 1:colour.index(")")].split(",")[:3])
    assert r > g and r > b, f"LINK LOST is not shown in red: {colour}"


def test_the_live_view_says_which_module_is_magnetically_disturbed(
        browser: Browser, tmp_path: Path, shots: Path) -> None:
    """A 30 µT field at the right shank while the emulated subject walks (what a steel frame
    does): the link bar says which module's heading the gyro now holds; the field is named
    undisturbed before the walk starts."""
    from fusion import synthetic
    from fusion.synthetic import MagDisturbance

    def calibrate(srv: ServerProcess) -> None:  # the emulated suit's figure-eight records
        with srv.client() as c:
            for module, rec in synthetic.suit_calibrations(0, "clean").items():
                c.put(f"/api/modules/{module}/calibration", json=rec.to_dict()).raise_for_status()

    with _live_page_on_an_emulated_suit(
            browser, tmp_path, calibrate,
            mag_disturbance=MagDisturbance(module="M6", strength_ut=30.0)) as (page, _):
        expect(page.locator("#live-magnetic")).to_have_text("magnetic field undisturbed",
                                                            timeout=20_000)
        expect(page.locator("#live-magnetic")).to_have_text(
            "magnetic field disturbed: Right shank (heading from the gyro)", timeout=40_000)
        _shot(page, shots, "live-magnetic-disturbance")


def test_the_live_view_says_which_gyro_clips(browser: Browser, tmp_path: Path,
                                            shots: Path) -> None:
    """The suit as the paper built it (±250 °/s, ±2 g, 5 Hz DLPF): normal gait clips the
    shank and foot gyros in every swing, the live joint angles below them are then off by
    tens of degrees, and the link bar says so, naming the range; standing, it says nothing."""
    with _live_page_on_an_emulated_suit(browser, tmp_path,
                                        profile="paper_hardware") as (page, _):
        expect(page.locator("#live-link")).to_contain_text("OK", timeout=20_000)
        expect(page.locator("#live-saturation")).to_have_count(0)  # the still start
        sat = page.locator("#live-saturation")
        expect(sat).to_contain_text("Right shank", timeout=40_000)
        expect(sat).to_contain_text("gyro saturated")
        expect(sat).to_contain_text("clips at ±250 °/s: joint angles unreliable")
        assert "Pelvis" not in sat.inner_text()
        _shot(page, shots, "live-gyro-saturation")


def test_a_field_turned_at_the_shank_is_flagged_by_the_knee_hinge(
        browser: Browser, tmp_path: Path, shots: Path) -> None:
    """An upload of the walk with the lab's 12 µT field at the right shank — a field that
    turns without changing its strength or dip, so the magnetic flag stays clean — is flagged
    by the hinge check in the header (the suit's modules calibrated, as in the clinic)."""
    from fusion import synthetic
    from fusion.synthetic import MagDisturbance

    context = browser.new_context(viewport={"width": 1366, "height": 768})
    page = context.new_page()
    try:
        with ServerProcess(tmp_path / "data") as srv:
            with srv.client() as c:
                for module, rec in synthetic.suit_calibrations(0, "clean").items():
                    c.put(f"/api/modules/{module}/calibration",
                          json=rec.to_dict()).raise_for_status()
                made = c.post("/api/subjects", json={"code": "HINGE-1", "height_m": None})
                assert made.status_code == 201, made.text
                capture = synthetic_capture(0, MagDisturbance(module="M6"))
                r = c.post("/api/sessions", data={"subject_code": "HINGE-1"},
                           files=[("file", ("hinge.cap", io.BytesIO(capture)))])
                assert r.status_code == 202, r.text
                sid = str(r.json()["id"])
                assert wait_ready(c, sid)["state"] == "ready"
            sign_in(context, *as_admin(srv))
            page.goto(f"{srv.url}/#/session/{sid}")
            _wait_points(page, ".joint-plot", 6)
            summary = page.locator("#quality-summary")
            expect(summary).to_contain_text("magnetic field: undisturbed")
            expect(summary).to_contain_text(
                re.compile(r"knee heading vs hinge: Right shank \d+°"))
            expect(summary).not_to_contain_text("Left shank")
            _shot(page, shots, "hinge-flag")
    finally:
        context.close()


def test_a_gap_in_time_is_marked_on_every_time_axis(browser: Browser, tmp_path: Path,
                                                     shots: Path) -> None:
    """An upload of the walk's CSV with a 5 s jump in its timestamps (issue 14, item 8): every
    joint plot carries the gap as a shape, the scrubber marks it, the header names it."""
    from test_gaps import gap_csv

    context = browser.new_context(viewport={"width": 1366, "height": 768})
    page = context.new_page()
    try:
        with ServerProcess(tmp_path / "data") as srv:
            with srv.client() as c:
                made = c.post("/api/subjects", json={"code": "GAP-1", "height_m": None})
                assert made.status_code == 201, made.text
                r = c.post("/api/sessions", data={"subject_code": "GAP-1"},
                           files=[("file", ("gap.csv", io.BytesIO(gap_csv(5.0))))])
                assert r.status_code == 202, r.text
                sid = str(r.json()["id"])
                assert wait_ready(c, sid)["state"] == "ready"
                timeline = c.get(f"/api/sessions/{sid}").json()["timeline"]
                assert len(timeline["gaps"]) == 1
            sign_in(context, *as_admin(srv))
            page.goto(f"{srv.url}/#/session/{sid}")
            _wait_points(page, ".joint-plot", 6)
            marked = page.eval_on_selector_all(".joint-plot", """els => els.map(e =>
                (e.layout.shapes || []).filter(s => s.name === 'gap').map(s => [s.x0, s.x1]))""")
            assert len(marked) == 6 and all(m == timeline["gaps"] for m in marked), marked
            expect(page.locator(".mark-gap")).to_have_count(1)
            expect(page.locator("#quality-summary")).to_contain_text("gaps in time")
            _shot(page, shots, "gap-marked")
    finally:
        context.close()
