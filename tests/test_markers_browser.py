"""Event markers in a real browser (Debian's Chromium, headless, against a real server): the
session page lists every marker and deletes one with its ✕.

Tried: a session holding a marker the old server stored at ``t_s: 1e999`` (written into its
database as it did) — once its page stopped at "Loading session…" with "Cannot read properties
of null" and stayed broken, with no way to delete the marker; now the page draws, lists it as
"time unknown" and deletes it; then a marker added with "+ Marker" and deleted from the list.
The browser, its flags and the JavaScript-error watch are test_browser's (imported).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from _server import ServerProcess, upload_walk
from playwright.sync_api import Browser, expect
from test_browser import _wait_points, as_admin, watched_page


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServerProcess, str]]:
    srv = ServerProcess(tmp_path_factory.mktemp("markers") / "data").start()
    try:
        with srv.client() as c:
            session = upload_walk(c)
        yield srv, session
    finally:
        srv.stop()


def _store_events(srv: ServerProcess, session_id: str, events: list[dict[str, Any]]) -> None:
    from app.db import Database
    from app.models import Session

    db = Database(f"sqlite:///{srv.data_dir / 'gaitdash.db'}")
    try:
        with db.session() as s:
            sess = s.get(Session, session_id)
            assert sess is not None
            sess.events = [{**e, "by": sess.owner} for e in events]
    finally:
        db.dispose()


def test_a_marker_without_a_time_is_listed_and_deleted(browser: Browser,
                                                       server: tuple[ServerProcess, str]
                                                       ) -> None:
    srv, sid = server
    _store_events(srv, sid, [{"t_s": 2.5, "label": "heel"},
                             {"t_s": float("inf"), "label": "broken"}])
    with watched_page(browser, signed_in=as_admin(srv)) as page:
        page.goto(f"{srv.url}/#/session/{sid}")
        _wait_points(page, ".joint-plot", 6)  # the page drew
        expect(page.locator("#marker-summary")).to_have_text("Markers (2)")
        page.click("#marker-summary")
        items = page.locator("#marker-items li")
        expect(items).to_have_count(2)
        expect(items.nth(1)).to_contain_text("broken · time unknown")
        items.nth(1).locator("button").click()
        expect(page.locator("#marker-summary")).to_have_text("Markers (1)")
        expect(page.locator("#marker-items li")).to_have_text(["heel · 2.50 s✕"])
        expect(page.locator(".mark-event")).to_have_count(1)
        # one added at the cursor, then deleted from the list
        page.fill("#marker-label", "stumble")
        page.click("#add-marker")
        expect(page.locator("#marker-summary")).to_have_text("Markers (2)")
        expect(page.locator(".mark-event")).to_have_count(2)
        page.locator("#marker-items li", has_text="stumble").locator("button").click()
        expect(page.locator("#marker-summary")).to_have_text("Markers (1)")
        expect(page.locator("#marker-status")).to_have_text("marker stumble deleted")
    with srv.client() as c:
        events = c.get(f"/api/sessions/{sid}").json()["timeline"]["events"]
        assert [(e["label"], e["t_s"]) for e in events] == [("heel", 2.5)]
