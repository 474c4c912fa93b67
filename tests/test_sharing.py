"""Review links and grants against a real server with the emulated suit.

Tried: a link for session A asked for session B by every route, by the 3D view (its own viewer
of A carries only A's body; B's viewer and a viewer of B are refused); a link to the running
live capture, streaming to its reviewer, then revoked — its live WebSocket and its 3D view's
proxied WebSocket close with 4401 at once and the viewer is gone; a link left to expire while
its 3D view is open (cut by the sweeper); a grant of one subject to a colleague (what it
opens, what it does not, and its withdrawal closing the colleague's open 3D view — scene and
control sockets with 4403 and the reason, at once, the sign-in untouched); a deleted session's
links; the audit trail of every share and of a review link's opening.
"""

from __future__ import annotations

import asyncio
import io
import json
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np
import pytest
import websockets
from _server import GAITDASH, ServerProcess, add_walk_sessions, synthetic_capture, wait_ready
from test_viewer import VISER_PROTOCOL, decode_viser_frame

from fusion.skeleton import BodyDimensions

HEIGHTS = {"SH-A": 1.62, "SH-B": 1.91}
REVOKED = 4401
WITHDRAWN = 4403


@dataclass
class Shared:
    srv: ServerProcess
    ids: dict[str, str]


@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Shared]:
    srv = ServerProcess(tmp_path_factory.mktemp("sharing") / "data",
                        args=["--emulator"]).start()
    try:
        with srv.client() as c:
            ids = add_walk_sessions(c, {"SH-A": (7, HEIGHTS["SH-A"]),
                                        "SH-B": (8, HEIGHTS["SH-B"])})
        yield Shared(srv, ids)
    finally:
        srv.stop()


def _link(c: httpx.Client, session_id: str, hours: float = 1.0) -> tuple[str, str]:
    """A new review link: (its id, its token)."""
    r = c.post(f"/api/sessions/{session_id}/links", json={"expires_in_hours": hours,
                                                          "label": "physio"})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["url"].startswith(c.base_url.scheme + "://") and "/#/review/" in body["url"]
    return body["id"], body["url"].rsplit("/", 1)[1]


def _bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _box_sizes(code: str) -> set[tuple[float, ...]]:
    dims = BodyDimensions.from_height(HEIGHTS[code])
    return {tuple(np.round(dims.box(s)[1], 6)) for s in ("pelvis", "left_thigh", "left_foot")}


async def _drive_viewer(srv: ServerProcess, viewer: dict[str, Any], token: str,
                        times: list[float]) -> list[dict[str, Any]]:
    """Connect to a viewer as the page does and steer it; every viser message received."""
    msgs: list[dict[str, Any]] = []
    async with websockets.connect(srv.ws_url + viewer["url"].rstrip("/"), origin=srv.url,  # type: ignore[arg-type]
                                  subprotocols=[VISER_PROTOCOL],  # type: ignore[list-item]
                                  additional_headers=_bearer(token), max_size=None) as vs, \
            websockets.connect(srv.ws_url + viewer["control"], origin=srv.url,  # type: ignore[arg-type]
                               additional_headers=_bearer(token)) as ctl:
        async def read() -> None:
            async for data in vs:
                assert isinstance(data, bytes)
                msgs.extend(decode_viser_frame(data))

        reader = asyncio.create_task(read())
        for t in times:
            await ctl.send(json.dumps({"t": t}))
            await ctl.recv()
        await asyncio.sleep(0.5)
        reader.cancel()
    return msgs


async def _handshake(url: str, token: str, origin: str) -> int:
    try:
        async with websockets.connect(url, origin=origin,  # type: ignore[arg-type]
                                      subprotocols=[VISER_PROTOCOL],  # type: ignore[list-item]
                                      additional_headers=_bearer(token)):
            return 101
    except websockets.InvalidStatus as e:
        return int(e.response.status_code)


def test_a_link_for_a_never_yields_a_byte_of_b(shared: Shared) -> None:
    srv, a, b = shared.srv, shared.ids["SH-A"], shared.ids["SH-B"]
    with srv.client() as c:
        _, token = _link(c, a)
        admin_viewer_b = c.post(f"/api/sessions/{b}/viewer").json()
    with srv.client(token) as r:
        me = r.get("/api/auth/me").json()
        assert me["role"] == "reviewer" and me["session_scope"] == a
        assert r.get(f"/api/sessions/{a}").json()["owner_name"] is None  # no names to links
        for path in (f"/api/sessions/{a}", f"/api/sessions/{a}/series?kind=joints",
                     f"/api/sessions/{a}/agreement?points=50"):
            assert r.get(path).status_code == 200, path
        for path in (f"/api/sessions/{b}", f"/api/sessions/{b}/series",
                     f"/api/sessions/{b}/agreement", f"/api/sessions/{b}/export/angles.csv",
                     f"/api/sessions/{a}/export/angles.csv", "/api/sessions", "/api/subjects",
                     f"/viser/{admin_viewer_b['viewer_id']}/"):
            got = r.get(path)
            assert got.status_code == 403, (path, got.status_code)
            assert got.json()["error"]["code"] in ("review_only", "forbidden"), path
        refused = r.post(f"/api/sessions/{b}/viewer")
        assert refused.status_code == 403
        assert refused.json()["error"] == {"code": "review_only", "message": "a review link "
                                           "shows its one session and nothing else",
                                           "detail": None}
        assert r.post(f"/api/sessions/{a}/markers", json={"t_s": 1}).status_code == 403
        assert r.delete(f"/api/sessions/{a}").status_code == 403
        assert r.post("/api/live/start", json={}).status_code == 403
        own = r.post(f"/api/sessions/{a}/viewer")
        assert own.status_code == 201, own.text
    assert asyncio.run(_handshake(srv.ws_url + admin_viewer_b["url"].rstrip("/"), token,
                                  srv.url)) == 403
    msgs = asyncio.run(_drive_viewer(srv, own.json(), token, [0.5 * i for i in range(1, 12)]))
    boxes = {tuple(np.round(m["props"]["dimensions"], 6)) for m in msgs
             if m["type"] == "BoxMessage"}
    assert _box_sizes("SH-A") <= boxes, "the reviewer's 3D view lacks its own session's body"
    assert not _box_sizes("SH-B") & boxes, "the reviewer's 3D view carried session B's body"
    assert len({tuple(np.round(m["wxyz"], 6)) for m in msgs
                if m["type"] == "SetOrientationMessage"}) > 10


async def _live_reviewer(srv: ServerProcess, token: str, admin: httpx.Client,
                         link_id: str) -> dict[str, Any]:
    """A reviewer streams the live capture and watches it in 3D; the link is revoked;
    how the sockets ended."""
    out: dict[str, Any] = {"frames": []}
    viewer = await asyncio.to_thread(
        lambda: httpx.post(f"{srv.url}/api/live/viewer", headers=_bearer(token), timeout=30))
    assert viewer.status_code == 201, viewer.text
    v = viewer.json()
    out["viewer"] = v
    live = await websockets.connect(f"{srv.ws_url}/api/live/ws", additional_headers=_bearer(
        token))
    vs = await websockets.connect(srv.ws_url + v["url"].rstrip("/"), origin=srv.url,  # type: ignore[arg-type]
                                  subprotocols=[VISER_PROTOCOL],  # type: ignore[list-item]
                                  additional_headers=_bearer(token), max_size=None)
    for _ in range(5):
        out["frames"].append(json.loads(await live.recv()))
        await live.send("ack")
    t0 = time.monotonic()
    revoke = await asyncio.to_thread(admin.delete, f"/api/links/{link_id}")
    assert revoke.status_code == 204

    async def until_closed(ws: Any, ack: bool) -> tuple[int | None, float]:
        try:
            while True:
                await ws.recv()
                if ack:
                    await ws.send("ack")
        except websockets.ConnectionClosed as e:
            return (e.rcvd.code if e.rcvd else None), time.monotonic() - t0

    out["live_closed"], out["viewer_closed"] = await asyncio.wait_for(asyncio.gather(
        until_closed(live, True), until_closed(vs, False)), 10)
    return out


def test_revoking_a_live_link_cuts_its_stream_and_3d_view_at_once(shared: Shared) -> None:
    srv = shared.srv
    with srv.client() as c:
        started = c.post("/api/live/start", json={"subject_code": "SH-LIVE"})
        assert started.status_code == 201, started.text
        sid = started.json()["session_id"]
        try:
            link_id, token = _link(c, sid)
            _, bob = srv.add_user("bob")
            deadline = time.monotonic() + 20
            while c.get("/api/live/status").json().get("session_id") != sid:
                assert time.monotonic() < deadline, "the live capture produced no state"
                time.sleep(0.2)
            with srv.client(bob) as other:  # a clinician it is not shared with: nothing
                assert other.get("/api/live/status").json() == {"active": True,
                                                                 "withheld": True}
            with srv.client(token) as r:
                status = r.get("/api/live/status").json()
                assert status["session_id"] == sid and status["active"]
            out = asyncio.run(_live_reviewer(srv, token, c, link_id))
        finally:
            c.post("/api/live/stop")
    assert all(f.get("session_id") == sid and "withheld" not in f for f in out["frames"])
    (live_code, live_s), (viewer_code, viewer_s) = out["live_closed"], out["viewer_closed"]
    assert live_code == REVOKED and viewer_code == REVOKED
    assert live_s < 2.0 and viewer_s < 2.0, (live_s, viewer_s)  # the promise: within 2 s
    with srv.client(token) as r:
        gone = r.get(out["viewer"]["url"])
        assert gone.status_code == 401
        assert gone.json()["error"]["code"] == "credential_invalid"
    with srv.client() as c:
        assert c.get(out["viewer"]["url"]).status_code == 404  # the viewer itself is closed
        links = c.get(f"/api/sessions/{sid}/links").json()
        assert [x["state"] for x in links] == ["revoked"]
        assert all(x["url"] is None for x in links)  # a token is shown once, never listed


def test_an_expiring_link_is_cut_when_it_expires(shared: Shared) -> None:
    srv, a = shared.srv, shared.ids["SH-A"]
    lifetime_s = 6.0  # room for opening the viewer first on a busy machine
    before = time.monotonic()
    with srv.client() as c:
        _, token = _link(c, a, hours=lifetime_s / 3600)
    made = time.monotonic()  # it expires between before + lifetime_s and made + lifetime_s
    with srv.client(token) as r:
        viewer = r.post(f"/api/sessions/{a}/viewer")
        assert viewer.status_code == 201
    v = viewer.json()

    async def hold() -> tuple[int | None, float]:
        async with websockets.connect(srv.ws_url + v["control"], origin=srv.url,  # type: ignore[arg-type]
                                      additional_headers=_bearer(token)) as ctl:
            try:
                while True:
                    await ctl.send(json.dumps({"t": 1.0}))
                    await ctl.recv()
                    await asyncio.sleep(0.2)
            except websockets.ConnectionClosed as e:
                return (e.rcvd.code if e.rcvd else None), time.monotonic()

    code, closed = asyncio.run(asyncio.wait_for(hold(), 30))
    # never before it expired; within the sweeper's 2 s after (+ 2 s for a busy machine)
    assert code == REVOKED, code
    assert before + lifetime_s <= closed <= made + lifetime_s + 2.0 + 2.0, (
        closed - before, closed - made)
    with srv.client(token) as r:
        expired = r.get(f"/api/sessions/{a}")
        assert expired.status_code == 401
        assert expired.json()["error"]["code"] == "credential_invalid"
    assert httpx.post(f"{srv.url}/api/auth/review", json={"token": token}).status_code == 401


async def _withdrawn_while_watching(srv: ServerProcess, viewer: dict[str, Any], token: str,
                                    admin: httpx.Client, grant_id: str
                                    ) -> dict[str, tuple[int | None, str, float]]:
    """The colleague's scene and control sockets open while the grant is withdrawn: how each
    was closed (code, reason, seconds after the withdrawal)."""
    async with websockets.connect(srv.ws_url + viewer["url"].rstrip("/"), origin=srv.url,  # type: ignore[arg-type]
                                  subprotocols=[VISER_PROTOCOL],  # type: ignore[list-item]
                                  additional_headers=_bearer(token), max_size=None) as vs, \
            websockets.connect(srv.ws_url + viewer["control"], origin=srv.url,  # type: ignore[arg-type]
                               additional_headers=_bearer(token)) as ctl:
        await ctl.send(json.dumps({"t": 1.0}))
        await ctl.recv()
        t0 = time.monotonic()
        gone = await asyncio.to_thread(admin.delete, f"/api/grants/{grant_id}")
        assert gone.status_code == 204

        async def until_closed(ws: Any) -> tuple[int | None, str, float]:
            try:
                while True:
                    await ws.recv()
            except websockets.ConnectionClosed as e:
                return ((e.rcvd.code, e.rcvd.reason) if e.rcvd else (None, "")) + (
                    time.monotonic() - t0,)

        scene, control = await asyncio.wait_for(asyncio.gather(until_closed(vs),
                                                               until_closed(ctl)), 10)
    return {"scene": scene, "control": control}


def test_a_grant_opens_one_subjects_sessions_to_a_colleague(shared: Shared) -> None:
    srv, a, b = shared.srv, shared.ids["SH-A"], shared.ids["SH-B"]
    _, carl = srv.add_user("carl")
    with srv.client() as admin, srv.client(carl) as colleague:
        assert colleague.get(f"/api/sessions/{a}").status_code == 403
        assert colleague.get("/api/sessions").json() == []
        grant = admin.post("/api/grants", json={"subject_code": "SH-A", "grantee": "carl"})
        assert grant.status_code == 201, grant.text
        assert admin.post("/api/grants", json={"subject_code": "SH-A", "grantee": "carl"}
                          ).status_code == 409
        assert [s["id"] for s in colleague.get("/api/sessions").json()] == [a]
        seen = colleague.get(f"/api/sessions/{a}")
        assert seen.status_code == 200 and seen.json()["owner_name"] == "admin"
        assert colleague.get(f"/api/sessions/{b}").status_code == 403
        assert colleague.get(f"/api/sessions/{a}/export/angles.csv").status_code == 200
        assert colleague.post(f"/api/sessions/{a}/markers", json={"t_s": 2.0}
                              ).status_code == 201
        assert colleague.delete(f"/api/sessions/{a}").status_code == 403
        assert colleague.post(f"/api/sessions/{a}/links", json={}).status_code == 403
        assert colleague.get("/api/grants").json()["received"][0]["subject_code"] == "SH-A"
        viewer = colleague.post(f"/api/sessions/{a}/viewer").json()
        assert colleague.get(viewer["url"]).status_code == 200
        closed = asyncio.run(_withdrawn_while_watching(srv, viewer, carl, admin,
                                                       grant.json()["id"]))
        for which, (code, reason, after) in closed.items():  # the page is told why, at once
            assert code == WITHDRAWN, (which, code, reason)
            assert reason == "access withdrawn: SH-A is no longer shared with you", which
            assert after < 1.5, (which, after)
        assert colleague.get(viewer["url"]).status_code == 404  # its 3D view closed
        assert colleague.get("/api/auth/me").status_code == 200  # the sign-in itself holds
        assert colleague.get(f"/api/sessions/{a}").status_code == 403
    audit = subprocess.run([str(GAITDASH), "data", "audit", "--data-dir", str(srv.data_dir),
                            "--limit", "0"], capture_output=True, text=True, check=True).stdout
    shares = [ln for ln in audit.splitlines() if f"grant={grant.json()['id']}" in ln]
    assert len(shares) == 2 and all(" share " in ln for ln in shares)  # given, withdrawn
    assert "withdrawn=true" in shares[0] and "withdrawn" not in shares[1]  # newest first


def test_deleting_a_session_revokes_its_links(shared: Shared) -> None:
    srv = shared.srv
    with srv.client() as c:
        r = c.post("/api/sessions", files=[("file", ("c.cap", io.BytesIO(
            synthetic_capture(9))))])
        sid = r.json()["id"]
        wait_ready(c, sid)
        _, token = _link(c, sid)
        with srv.client(token) as reviewer:
            assert reviewer.get(f"/api/sessions/{sid}").status_code == 200
            assert c.delete(f"/api/sessions/{sid}").status_code == 204
            assert reviewer.get(f"/api/sessions/{sid}").status_code == 401


def test_opening_a_review_link_is_audited_with_its_session(shared: Shared) -> None:
    srv, a = shared.srv, shared.ids["SH-A"]
    with srv.client() as c:
        link_id, token = _link(c, a)
    opened = httpx.post(f"{srv.url}/api/auth/review", json={"token": token}, timeout=30)
    assert opened.status_code == 200, opened.text
    forged = httpx.post(f"{srv.url}/api/auth/review", json={"token": "f" * 43}, timeout=30)
    assert forged.status_code == 401
    audit = subprocess.run([str(GAITDASH), "data", "audit", "--data-dir", str(srv.data_dir),
                            "--limit", "0"], capture_output=True, text=True, check=True).stdout
    mine = [ln.split() for ln in audit.splitlines() if f"link:{link_id}" in ln]
    assert [(ln[2], ln[3]) for ln in mine] == [("sign_in", a)]
    assert {"via=review_link", "result=ok"} <= set(mine[0])
    assert token not in audit and "f" * 43 not in audit
    assert any(ln.split()[1] == "unknown" and "via=review_link" in ln and "result=refused" in ln
               for ln in audit.splitlines())
