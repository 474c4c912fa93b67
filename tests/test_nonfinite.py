"""Numbers at the API's edge are finite, a refusal always serialises, and a marker can be
deleted.

Python's JSON parser reads ``NaN``, ``Infinity`` and ``1e999`` (→ infinity), which JSON itself
cannot carry. Tried, on a real server: each of them as a marker's time (once ``1e999`` was
stored, answered as null, and the owner's page broke for good), a subject's height, a review
link's expiry and a token's lifetime (once NaN answered 500: the validation error holding NaN
could not be serialised), the zoom window of the series and of the playback export, and as a
3D viewer's cursor; a NUL byte in a static file's path (once 500); deleting markers — one of
two, an unknown one, as a review link — and a marker the old server stored at infinity, which
the session's detail now answers with a null time and an id to delete it by.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from _server import ServerProcess, upload_walk

NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e999")


@dataclass
class World:
    srv: ServerProcess
    session: str


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Iterator[World]:
    srv = ServerProcess(tmp_path_factory.mktemp("nonfinite") / "data").start()
    try:
        with srv.client() as c:
            session = upload_walk(c)
        yield World(srv, session)
    finally:
        srv.stop()


def _post_raw(c: httpx.Client, path: str, text: str) -> httpx.Response:
    return c.post(path, content=text.encode(), headers={"content-type": "application/json"})


def _refused_at(r: httpx.Response, field: str) -> None:
    """A 422 whose body is JSON (not a 500) naming ``field`` as not a finite number."""
    assert r.status_code == 422, r.text
    body = json.loads(r.text)  # strict: no NaN in the answer either
    errors = body["error"]["detail"]["errors"]
    assert any(e["loc"][-1] == field and e["type"] == "finite_number" for e in errors), errors


@pytest.mark.parametrize("number", NON_FINITE)
def test_a_non_finite_number_in_a_body_is_a_422_and_stores_nothing(world: World, number: str
                                                                   ) -> None:
    with world.srv.client() as c:
        sid = world.session
        _refused_at(_post_raw(c, f"/api/sessions/{sid}/markers",
                              f'{{"t_s": {number}, "label": "x"}}'), "t_s")
        _refused_at(_post_raw(c, "/api/subjects", f'{{"code": "NF-1", "height_m": {number}}}'),
                    "height_m")
        _refused_at(_post_raw(c, f"/api/sessions/{sid}/links",
                              f'{{"expires_in_hours": {number}}}'), "expires_in_hours")
        assert world.srv.username and world.srv.password
        _refused_at(_post_raw(c, "/api/auth/tokens", json.dumps(
            {"username": world.srv.username, "password": world.srv.password})[:-1]
            + f', "expires_in_days": {number}}}'), "expires_in_days")
        detail = c.get(f"/api/sessions/{sid}").json()
        assert [e for e in detail["timeline"]["events"] if e["label"] == "x"] == []
        assert all(s["code"] != "NF-1" for s in c.get("/api/subjects").json())
        assert c.get(f"/api/sessions/{sid}/links").json() == []


@pytest.mark.parametrize("number", ["nan", "inf", "-inf", "1e999"])
def test_a_non_finite_window_is_a_422(world: World, number: str) -> None:
    with world.srv.client() as c:
        for path in (f"/api/sessions/{world.session}/series?t0={number}",
                     f"/api/sessions/{world.session}/export/playback.html?t1={number}"):
            r = c.get(path)
            assert r.status_code == 422, (path, r.text)
            json.loads(r.text)


def test_a_non_finite_cursor_is_refused_by_the_viewer(world: World) -> None:
    import asyncio

    import websockets

    with world.srv.client() as c:
        viewer = c.post(f"/api/sessions/{world.session}/viewer").json()

    async def talk() -> list[Any]:
        async with websockets.connect(world.srv.ws_url + viewer["control"],
                                      additional_headers=world.srv.headers) as ws:
            out = []
            for text in ('{"t": NaN}', '{"t": Infinity}', '{"t": 1.0}'):
                await ws.send(text)
                out.append(json.loads(await ws.recv()))
            return out

    nan, inf, ok = asyncio.run(talk())
    assert "finite" in nan["error"] and "finite" in inf["error"], (nan, inf)
    assert ok["t"] == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("path", ["/static/%00", "/static/js/main.js%00.png",
                                  "/static/js/%00main.js"])
def test_a_nul_byte_in_a_static_path_is_a_404(world: World, path: str) -> None:
    r = httpx.get(world.srv.url + path)
    assert r.status_code == 404, r.text
    assert r.json()["error"]["code"] == "not_found"


def test_markers_can_be_deleted_by_their_id(world: World) -> None:
    with world.srv.client() as c:
        sid = world.session
        c.post(f"/api/sessions/{sid}/markers", json={"t_s": 1.0, "label": "keep"})
        events = c.post(f"/api/sessions/{sid}/markers",
                        json={"t_s": 2.0, "label": "drop"}).json()["events"]
        drop = next(e for e in events if e["label"] == "drop")
        link = c.post(f"/api/sessions/{sid}/links", json={"expires_in_hours": 1}).json()
        reviewer = httpx.post(f"{world.srv.url}/api/auth/review",
                              json={"token": link["url"].rsplit("/", 1)[1]})
        refused = httpx.delete(f"{world.srv.url}/api/sessions/{sid}/markers/{drop['id']}",
                               cookies=reviewer.cookies,
                               headers={"X-CSRF-Token": reviewer.json()["csrf"]})
        assert refused.status_code == 403, refused.text
        r = c.delete(f"/api/sessions/{sid}/markers/{drop['id']}")
        assert r.status_code == 200, r.text
        assert [e["label"] for e in r.json()["events"]] == ["keep"]
        assert c.delete(f"/api/sessions/{sid}/markers/{drop['id']}").status_code == 404
        detail = c.get(f"/api/sessions/{sid}").json()
        assert [e["label"] for e in detail["timeline"]["events"]] == ["keep"]
        c.delete(f"/api/sessions/{sid}/markers/{detail['timeline']['events'][0]['id']}")


def test_a_marker_stored_at_infinity_answers_null_and_can_be_deleted(world: World) -> None:
    """What the old server stored for ``t_s: 1e999``, written into its database as it did."""
    from app.db import Database
    from app.models import Session

    db = Database(f"sqlite:///{world.srv.data_dir / 'gaitdash.db'}")
    try:
        with db.session() as s:
            sess = s.get(Session, world.session)
            assert sess is not None
            sess.events = [*(sess.events or []), {"t_s": float("inf"), "label": "bad",
                                                  "by": sess.owner}]
    finally:
        db.dispose()
    with world.srv.client() as c:
        r = c.get(f"/api/sessions/{world.session}")
        assert r.status_code == 200, r.text
        bad = next(e for e in r.json()["timeline"]["events"] if e["label"] == "bad")
        assert bad["t_s"] is None and bad["id"]
        gone = c.delete(f"/api/sessions/{world.session}/markers/{bad['id']}")
        assert gone.status_code == 200, gone.text
        assert all(e["label"] != "bad" for e in gone.json()["events"])
