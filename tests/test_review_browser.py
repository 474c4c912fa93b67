"""Sharing in a real browser (Debian's Chromium, headless, against a real server): a review link
made from the session's Share panel and opened in a fresh browser with no account; what the
reviewer sees and may not do; the link revoked while its page is open (the page says access
ended, its WebSockets are closed with 4401, its requests answer 401); an expired link; the live
view of a running capture through a link; a subject shared with a colleague and withdrawn.

The browser, its flags, the Content-Security-Policy and JavaScript-error watch and the sign-in
helper are test_browser's (imported, not copied).
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from _server import ServerProcess, wait_ready
from playwright.sync_api import Browser, Page, WebSocket, expect
from test_browser import (
    _capture,
    _points,
    _shot,
    _wait_points,
    as_admin,
    watched_page,
)

#: the page's own WebSockets (the top frame: the 3D view's control and the live stream) record
#: how they closed; viser's socket in the iframe is watched from Playwright
CLOSE_WATCH = """if (window.top === window) {
  window.__closes = [];
  const Native = window.WebSocket;
  window.WebSocket = class extends Native {
    constructor(...args) {
      super(...args);
      this.addEventListener('close', (e) => window.__closes.push({url: String(args[0]),
                                                                 code: e.code}));
    }
  };
}"""

FETCH_JS = """async ([url, method, csrf]) => {
  const headers = csrf ? {'X-CSRF-Token': csrf, 'Content-Type': 'application/json'}
                       : {'Content-Type': 'application/json'};
  const r = await fetch(url, {method, headers, body: method === 'GET' ? undefined : '{}'});
  let code = null;
  try { code = (await r.json()).error.code; } catch (e) { /* no JSON error body */ }
  return [r.status, code];
}"""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServerProcess, str, str]]:
    """A server with the demo session (the administrator's) and a second, uploaded one."""
    srv = ServerProcess(tmp_path_factory.mktemp("review") / "data", demo=True,
                        args=["--emulator"]).start()
    with srv.client() as c:
        demo = c.get("/api/sessions").json()[0]["id"]
        assert wait_ready(c, demo)["state"] == "ready"
        r = c.post("/api/sessions", files=[("file", ("other.cap", _capture(3)))],
                   data={"subject_code": "OTHER-1"})
        assert r.status_code == 202, r.text
        other = r.json()["id"]
        assert wait_ready(c, other)["state"] == "ready"
    yield srv, demo, other
    srv.stop()


def _fetch(page: Page, url: str, method: str = "GET", csrf: str | None = None
           ) -> tuple[int, str | None]:
    status, code = page.evaluate(FETCH_JS, [url, method, csrf])
    return int(status), code


def _link_from_share_panel(owner: Page, srv: ServerProcess, session: str, label: str) -> str:
    owner.goto(f"{srv.url}/#/session/{session}")
    owner.click(".tab[data-tab=share]")
    expect(owner.locator("#share-expiry")).to_have_value("72")  # 3 days unless chosen
    owner.fill("#share-label", label)
    owner.click("#share-create")
    expect(owner.locator("#share-created")).to_contain_text("not shown again")
    url = owner.input_value("#share-url")
    assert url.startswith(f"{srv.url}/#/review/"), url
    owner.context.grant_permissions(["clipboard-read", "clipboard-write"], origin=srv.url)
    owner.click("#share-url-copy")
    expect(owner.locator("#share-url-copied")).to_have_text("Copied.")
    assert owner.evaluate("navigator.clipboard.readText()") == url
    row = owner.locator("#share-links tbody tr", has_text=label)
    expect(row).to_have_attribute("data-state", "active")
    return url


def _viser_sockets(page: Page) -> list[WebSocket]:
    sockets: list[WebSocket] = []
    page.on("websocket", lambda ws: sockets.append(ws) if "/viser/" in ws.url else None)
    return sockets


def _wait_3d(page: Page, sockets: list[WebSocket]) -> WebSocket:
    """The 3D view is up: its canvas drawn and viser's socket through the proxy open."""
    expect(page.frame_locator("#viewer-frame").locator("canvas").first).to_be_visible(
        timeout=30_000)
    deadline = time.monotonic() + 30
    while not sockets or sockets[-1].is_closed():
        assert time.monotonic() < deadline, "viser's WebSocket never opened"
        page.wait_for_timeout(200)
    return sockets[-1]  # the newest: a page left behind takes its sockets with it


def test_a_review_link_shows_one_session_read_only_until_it_is_revoked(
        browser: Browser, server: Any) -> None:
    srv, demo, other = server
    with watched_page(browser, signed_in=as_admin(srv)) as owner:
        url = _link_from_share_panel(owner, srv, demo, "physio, remote review")
        token = url.rsplit("/", 1)[-1]

        with watched_page(browser) as rp:  # a fresh context: no cookie, no account
            rp.context.add_init_script(CLOSE_WATCH)
            viser = _viser_sockets(rp)
            rp.goto(url)
            _wait_points(rp, ".joint-plot", 6)
            _wait_3d(rp, viser)
            assert token not in rp.url, rp.url
            assert rp.url == f"{srv.url}/#/session/{demo}/overview"
            assert rp.evaluate("location.href") == rp.url
            # the history: the new tab's blank page, then this one — no entry holds the token;
            # back and forth again the page reloads as the reviewer (the cookie, not the token)
            assert rp.evaluate("history.length") == 2
            rp.go_back()
            assert rp.url == "about:blank"
            rp.go_forward()
            assert rp.url == f"{srv.url}/#/session/{demo}/overview"
            _wait_points(rp, ".joint-plot", 6)
            _wait_3d(rp, viser)
            expect(rp.locator("#review-banner")).to_contain_text("Review link · read-only · "
                                                                 "expires")
            expect(rp.locator("#who")).to_contain_text("reviewer")
            for nav in ("sessions", "live", "accounts"):
                expect(rp.locator(f"[data-nav={nav}]")).to_be_hidden()
            tabs = rp.locator(".tab").all_inner_texts()
            assert tabs == ["Overview", "Segments", "Agreement"], tabs
            for absent in ("#add-marker", "#upload-input", ".tab[data-tab=share]",
                           ".tab[data-tab=export]"):
                expect(rp.locator(absent)).to_have_count(0)
            rp.click(".tab[data-tab=segments]")
            _wait_points(rp, ".euler-plot", 21)

            # what the link may not do, asked by the page itself (its cookie, its origin)
            me = rp.evaluate("async () => (await fetch('/api/auth/me')).json()")
            assert me["role"] == "reviewer" and me["session_scope"] == demo
            csrf = me["csrf"]
            assert _fetch(rp, "/api/sessions") == (403, "review_only")
            assert _fetch(rp, f"/api/sessions/{other}") == (403, "review_only")
            assert _fetch(rp, f"/api/sessions/{demo}/export/angles.csv") == (403, "review_only")
            assert _fetch(rp, "/api/live/start", "POST", csrf) == (403, "review_only")
            assert _fetch(rp, "/api/live/start", "POST") == (403, "csrf")  # no token: no change
            assert _fetch(rp, f"/api/sessions/{demo}")[0] == 200

            # other pages are refused on the page, not shown empty; leaving the session closes
            # its 3D viewer (a change: the page's CSRF token goes with it)
            with rp.expect_response(lambda r: r.request.method == "DELETE"
                                    and "/api/viewers/" in r.url) as closing:
                rp.evaluate("location.hash = '#/'")
            assert closing.value.status == 204
            for where in ("#/", "#/live", "#/accounts", f"#/session/{other}"):
                rp.evaluate(f"location.hash = '{where}'")
                expect(rp.locator("#review-only")).to_have_text(
                    "This review link shows one session only")
                expect(rp.locator("#session-table")).to_have_count(0)
                expect(rp.locator("#live-connect")).to_have_count(0)
            rp.click("#page-notice a")  # back to the session
            _wait_points(rp, ".joint-plot", 6)
            sock = _wait_3d(rp, viser)

            # the owner revokes the link on the Share panel while the page is open
            row = owner.locator("#share-links tbody tr", has_text="physio, remote review")
            row.locator("button[data-action=revoke]").click()
            revoked_at = time.monotonic()
            expect(row).to_have_attribute("data-state", "revoked")
            expect(rp.locator("#signin-notice")).to_contain_text(
                "Access to this session has ended (the link was revoked or expired)",
                timeout=5_000)
            ended_s = time.monotonic() - revoked_at
            expect(rp.locator("#viewer-frame")).to_have_count(0)  # no frozen 3D view
            expect(rp.locator(".joint-plot")).to_have_count(0)
            expect(rp.locator("#signin-form")).to_be_hidden()  # offered, not forced
            deadline = time.monotonic() + 5
            while not sock.is_closed():
                assert time.monotonic() < deadline, "viser's WebSocket stayed open"
                rp.wait_for_timeout(100)
            closes = rp.evaluate("window.__closes")
            control = [c for c in closes if "/control" in c["url"]]
            assert control and control[-1]["code"] == 4401, closes
            assert _fetch(rp, f"/api/sessions/{demo}") == (401, "credential_invalid")
            expect(rp.locator("#review-banner")).to_be_hidden()
            rp.click("#signin-offer")
            expect(rp.locator("#signin-form")).to_be_visible()
            print(f"\nthe reviewer's page said access ended {ended_s:.2f} s after the revoke")


def test_an_expired_review_link_says_so(browser: Browser, server: Any) -> None:
    srv, demo, _ = server
    with srv.client() as c:
        gone = c.post(f"/api/sessions/{demo}/links",
                      json={"expires_in_hours": 0.0003, "label": "one second"}).json()
    made = time.monotonic()
    while time.monotonic() < made + 0.0003 * 3600 + 0.3:  # the link's expiry, on the clock
        time.sleep(0.1)
    with watched_page(browser) as rp:
        rp.goto(gone["url"])
        expect(rp.locator("#signin-notice")).to_contain_text(
            "This review link has expired or was revoked")
        assert "/review/" not in rp.url, rp.url
        expect(rp.locator(".session-header")).to_have_count(0)
        expect(rp.locator("#signin-offer")).to_be_visible()
        assert _fetch(rp, f"/api/sessions/{demo}")[0] == 401

    # a link that expires while its page is open: the page says so by itself, within 15 s.
    # The page must have opened before the expiry for that to prove anything: a machine too
    # busy to open it in time gets a link twice as long, not a failure
    for lifetime_s in (25, 50, 100):
        with srv.client() as c:
            short = c.post(f"/api/sessions/{demo}/links",
                           json={"expires_in_hours": lifetime_s / 3600,
                                 "label": f"{lifetime_s} s"}).json()
        made = time.monotonic()
        with watched_page(browser) as rp:
            rp.goto(short["url"])
            expect(rp.locator(".session-header h1, #signin-notice").first).to_be_visible(
                timeout=(lifetime_s + 15) * 1000)
            if time.monotonic() - made >= lifetime_s - 1:
                continue  # opened too late to see it end while open
            expect(rp.locator(".session-header h1")).to_contain_text("DEMO-001")
            expect(rp.locator("#signin-notice")).to_contain_text(
                "Access to this session has ended", timeout=(lifetime_s + 15) * 1000)
            assert time.monotonic() - made < lifetime_s + 15
            break
    else:
        raise AssertionError("the page never opened before its link expired (100 s)")


def test_a_review_link_to_the_running_capture_shows_it_live(browser: Browser, server: Any,
                                                           shots: Path) -> None:
    srv, _, _ = server
    with srv.client() as c:
        r = c.post("/api/live/start", json={"subject_code": "LIVE-REVIEW"})
        assert r.status_code == 201, r.text
        live = r.json()["session_id"]
        url = c.post(f"/api/sessions/{live}/links", json={"label": "watch live"}).json()["url"]
        try:
            with watched_page(browser) as rp:
                viser = _viser_sockets(rp)
                rp.goto(url)
                expect(rp.locator("#live-watching")).to_be_visible(timeout=20_000)
                expect(rp.locator("#live-link")).to_contain_text("LINK OK", timeout=20_000)
                for control in ("#live-connect", "#live-stop", "#live-marker", "#live-check"):
                    expect(rp.locator(control)).to_have_count(0)
                _wait_3d(rp, viser)
                deadline = time.monotonic() + 30  # joint angles after the subject's stand
                while max(_points(rp, ".live-plot") or [0]) == 0:
                    assert time.monotonic() < deadline, "no live joint angles"
                    rp.wait_for_timeout(500)
                _shot(rp, shots, "review-live")
                assert _fetch(rp, "/api/live/check") == (403, "review_only")
                assert _fetch(rp, "/api/live/status")[0] == 200
                stopped = c.post("/api/live/stop")
                assert stopped.status_code == 200, stopped.text
                # the capture is over: the recorded session, analysed, in the same page (a
                # short capture may lack the initial stand: the page then says so itself,
                # "ready · no joint angles")
                expect(rp.locator(".session-header #session-state")).to_have_text(
                    re.compile(r"^ready( · no joint angles)?$"), timeout=120_000)
                expect(rp.locator("#live-watching")).to_have_count(0)
                assert rp.locator(".tab").all_inner_texts() == [
                    "Overview", "Segments", "Agreement"]
                assert rp.url.startswith(f"{srv.url}/#/session/{live}")
        finally:
            if c.get("/api/live/status").json().get("active"):
                c.post("/api/live/stop")


def test_a_subject_shared_with_a_colleague_and_withdrawn(browser: Browser,
                                                        server: Any) -> None:
    srv, demo, _ = server
    password, _ = srv.add_user("colleague")
    with watched_page(browser, signed_in=as_admin(srv)) as owner, \
            watched_page(browser, signed_in=(srv.url, "colleague", password)) as mate:
        mate.goto(srv.url + "/#/")
        expect(mate.locator("#sessions-status")).to_have_text("No sessions match.")

        owner.goto(f"{srv.url}/#/session/{demo}/share")
        owner.fill("#grant-user", "nobody-by-that-name")
        owner.click("#grant-create")
        expect(owner.locator("#grant-status")).to_contain_text("No active account")
        owner.fill("#grant-user", "colleague")
        owner.click("#grant-create")
        expect(owner.locator("#grant-status")).to_have_text(
            "DEMO-001 is now shared with colleague.")
        expect(owner.locator("#grant-list li[data-grantee=colleague]")).to_be_visible()

        mate.reload()
        expect(mate.locator(f"#session-table tr[data-session='{demo}']")).to_be_visible()
        mate.click(f"#session-table tr[data-session='{demo}']")
        _wait_points(mate, ".joint-plot", 6)
        expect(mate.locator("#shared-badge")).to_be_visible()
        assert mate.locator(".tab").all_inner_texts() == [
            "Overview", "Segments", "Agreement", "Export"]  # a grantee exports, never shares
        expect(mate.locator("#add-marker")).to_be_visible()

        expect(mate.locator("#viewer-frame")).to_be_visible()  # its 3D view is open
        owner.locator("#grant-list li[data-grantee=colleague] button").click()
        expect(owner.locator("#grant-list")).to_contain_text("not shared with anyone")
        # the colleague's open page is told at once and goes back to the list, still signed in
        expect(mate.locator("#access-notice")).to_have_text(
            "Access withdrawnDEMO-001 is no longer shared with you.", timeout=5000)
        assert mate.url == srv.url + "/#/"
        expect(mate.locator("#sessions-status")).to_have_text("No sessions match.")
        expect(mate.locator("#who")).to_contain_text("colleague")
        mate.reload()  # said once: a reload shows the list alone
        expect(mate.locator("#sessions-status")).to_have_text("No sessions match.")
        expect(mate.locator("#access-notice")).to_have_count(0)


def test_a_clinician_opening_a_review_link_is_asked_first(browser: Browser, server: Any,
                                                         shots: Path) -> None:
    """The link's cookie would replace a signed-in clinician's in that browser: the page asks,
    and staying keeps the sign-in; going signs the clinician out (revoked, not orphaned)."""
    srv, demo, _ = server
    with srv.client() as c:
        url = c.post(f"/api/sessions/{demo}/links", json={"label": "own test"}).json()["url"]
    with watched_page(browser, signed_in=as_admin(srv)) as pg:
        pg.goto(url)
        expect(pg.locator("#review-confirm")).to_be_visible()
        _shot(pg, shots, "review-ask-first")
        assert "/review/" not in pg.url
        pg.click("#review-stay")
        expect(pg.locator("#session-table")).to_be_visible()
        expect(pg.locator("#who")).to_contain_text(srv.username or "")
        clinician = pg.evaluate("async () => (await fetch('/api/auth/me')).json()")
        assert clinician["role"] == "admin"

        cookie = next(k["value"] for k in pg.context.cookies() if k["name"] == "gaitdash_auth")
        pg.goto(url)
        pg.click("#review-go")
        expect(pg.locator("#review-banner")).to_contain_text("Review link · read-only")
        expect(pg).to_have_url(f"{srv.url}/#/session/{demo}/overview")
        me = pg.evaluate("async () => (await fetch('/api/auth/me')).json()")
        assert me["role"] == "reviewer"
        gone = httpx.get(f"{srv.url}/api/auth/me", timeout=30,  # the former cookie: revoked
                         headers={"Cookie": f"gaitdash_auth={cookie}"})
        assert gone.status_code == 401
        pg.click("#sign-out")  # "Leave review": the link stays valid, the browser forgets it
        expect(pg.locator("#signin-notice")).to_contain_text("You left the review")
        assert _fetch(pg, "/api/auth/me") == (401, "unauthenticated")
