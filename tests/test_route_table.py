"""Every door checked: walks the app's own route table (so a route added later is tried too)
and knocks on each one, HTTP and WebSocket, against a real server with:

- no credential, and a made-up one → 401 (WebSocket handshakes: 403);
- an expired review link and a revoked one → 401 (handshakes: 403);
- a review link for **another** session → 403 on every route but "who am I" and sign-out;
- a **wrong account** (a clinician the session is not shared with) → 403 on every route that
  names a session, a viewer, a link, a grant or a subject, and on the account routes.

The only routes answering without a credential are ``app.auth.PUBLIC_ROUTES`` (reviewed).
A route with a path parameter this table cannot fill fails the test until it is added, so
nobody can add a door without saying what it guards.
"""

from __future__ import annotations

import asyncio
import json
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import httpx
import pytest
import websockets
from _server import ServerProcess, add_walk_sessions
from fastapi.routing import APIRoute, APIWebSocketRoute, iter_route_contexts
from pydantic import BaseModel

from app.auth import PUBLIC_ROUTES, is_public_path
from app.inputs import ApiIn
from app.main import create_app
from app.settings import Settings
from app.upload import UPLOAD_ROUTES

#: bodies for routes whose input is validated before the route can refuse (a 422 would hide
#: whether the door is shut); everything else gets ``{}``
BODIES: dict[tuple[str, str], Any] = {
    ("POST", "/api/sessions/{session_id}/markers"): {"t_s": 1.0},
    ("POST", "/api/auth/password"): {"current_password": "x" * 12, "new_password": "y" * 12},
    ("POST", "/api/grants"): {"subject_code": "RT-A", "grantee": "carol"},
    ("POST", "/api/users"): {"username": "mallory"},
    ("POST", "/api/live/calibration"): {"module": "M1"},
    ("PUT", "/api/modules/{module_code}/calibration"): {},
    ("PUT", "/api/sessions/{session_id}/mapping"): {"mapping": {"00B40B91": "pelvis"}},
}
#: what a review link for another session may still do: ask who it is, and leave
REVIEWER_OPEN = {("GET", "/api/auth/me"): 200, ("POST", "/api/auth/logout"): 204}
#: path parameters naming something of the session under test (a wrong account gets 403)
SCOPED_PARAMS = {"session_id", "viewer_id", "link_id", "grant_id", "subject_id", "marker_id"}


@dataclass(frozen=True)
class Door:
    kind: str  # "http" | "ws"
    method: str
    path: str

    @property
    def params(self) -> set[str]:
        return set(re.findall(r"{(\w+)(?::\w+)?}", self.path))

    @property
    def public(self) -> bool:
        return (self.method, self.path) in PUBLIC_ROUTES


def doors(tmp_path: Path) -> list[Door]:
    """The app's routes as built (no server started): every method of every HTTP route and
    every WebSocket route."""
    app = create_app(Settings(data_dir=tmp_path / "routes"))
    out: list[Door] = []
    for ctx in iter_route_contexts(app.routes):  # routers' routes with their prefixes
        route, path = ctx.original_route, str(ctx.path)
        if isinstance(route, APIRoute):
            out += [Door("http", m, path) for m in sorted(route.methods)]
        elif isinstance(route, APIWebSocketRoute):
            out.append(Door("ws", "WS", path))
        else:
            raise AssertionError(f"route {path} is neither an API route nor a WebSocket "
                                 "route: this test cannot check it")
    return out


@dataclass
class World:
    srv: ServerProcess
    fill: dict[str, str]
    session_b: str
    bob: str  # a clinician's token: nothing is shared with bob
    link_b: str  # a review link's token, for session B
    expired: str
    revoked: str


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Iterator[World]:
    srv = ServerProcess(tmp_path_factory.mktemp("routes") / "data").start()
    try:
        with srv.client() as c:
            ids = add_walk_sessions(c, {"RT-A": (3, None), "RT-B": (4, None)})
            a, b = ids["RT-A"], ids["RT-B"]
            _, bob = srv.add_user("bob")
            srv.add_user("carol")
            grant = c.post("/api/grants", json={"subject_code": "RT-B", "grantee": "carol"})
            assert grant.status_code == 201, grant.text

            def link(sid: str, hours: float = 1.0) -> dict[str, Any]:
                r = c.post(f"/api/sessions/{sid}/links", json={"expires_in_hours": hours})
                assert r.status_code == 201, r.text
                return dict(r.json())

            link_a = link(a)
            link_b = link(b)
            expired = link(a, 0.0003)  # about a second
            revoked = link(a)
            assert c.delete(f"/api/links/{revoked['id']}").status_code == 204
            subject_a = next(x["id"] for x in c.get("/api/subjects").json()
                             if x["code"] == "RT-A")
            viewer = c.post(f"/api/sessions/{a}/viewer")
            assert viewer.status_code == 201, viewer.text
        time.sleep(1.3)

        def token(lk: dict[str, Any]) -> str:
            return str(lk["url"].rsplit("/", 1)[1])

        fill = {"session_id": a, "viewer_id": viewer.json()["viewer_id"],
                "link_id": link_a["id"], "grant_id": grant.json()["id"],
                "subject_id": subject_a, "username": "carol", "module_code": "M1",
                "path": "js/main.js", "marker_id": "0123456789abcdef"}
        yield World(srv, fill, b, bob, token(link_b), token(expired), token(revoked))
    finally:
        srv.stop()


def _url(door: Door, fill: dict[str, str]) -> str:
    path = door.path
    for name in door.params:
        path = re.sub(r"\{" + name + r"(?::\w+)?\}", fill[name], path)
    return path


def _knock(srv: ServerProcess, door: Door, fill: dict[str, str], token: str | None
           ) -> int:
    """The status a door answers ``token`` with (None: no credential at all); for a
    WebSocket the handshake's HTTP status (101 if it opened)."""
    return _answer(srv, door, fill, token)[0]


def _answer(srv: ServerProcess, door: Door, fill: dict[str, str], token: str | None
            ) -> tuple[int, str]:
    """The status and body a door answers ``token`` with (a WebSocket: the handshake's
    status, no body)."""
    headers = {"Authorization": f"Bearer {token}"} if token is not None else {}
    url = _url(door, fill)
    if door.kind == "ws":
        async def attempt() -> int:
            try:
                async with websockets.connect(srv.ws_url + url, origin=srv.url,  # type: ignore[arg-type]
                                              additional_headers=headers, open_timeout=10):
                    return 101
            except websockets.InvalidStatus as e:
                return int(e.response.status_code)
        return asyncio.run(attempt()), ""
    body = BODIES.get((door.method, door.path), {})
    r = httpx.request(door.method, srv.url + url, headers=headers, timeout=30,
                      json=body if door.method in ("POST", "PUT", "PATCH") else None,
                      follow_redirects=False)
    return r.status_code, r.text


@pytest.fixture(scope="module")
def routes(tmp_path_factory: pytest.TempPathFactory) -> list[Door]:
    found = doors(tmp_path_factory.mktemp("table"))
    assert len(found) > 40, "the route table looks empty"
    return found


def test_every_path_parameter_is_known(routes: list[Door], world: World) -> None:
    unknown = {(d.path, p) for d in routes for p in d.params
               if p not in world.fill and not d.public}
    assert not unknown, f"routes with parameters this table cannot fill: {unknown} — add " \
        "them (and say in SCOPED_PARAMS whether they name something of a session)"


def test_only_the_reviewed_routes_are_public(routes: list[Door], world: World) -> None:
    public = {(d.method, d.path) for d in routes if d.public}
    assert public == set(PUBLIC_ROUTES), "PUBLIC_ROUTES names a route that does not exist"
    for door in routes:  # the gate (which answers before a body is read) agrees
        if door.kind == "http":
            assert is_public_path(door.method, _url(door, world.fill)) == door.public, door
    for door in routes:  # … and they do answer a stranger (sign-in: 422 for an empty form)
        if door.public:
            assert _knock(world.srv, door, world.fill, None) in (200, 422), door
    for door in routes:
        if door.public:
            continue
        for token in (None, "not-a-token"):
            status = _knock(world.srv, door, world.fill, token)
            want = 403 if door.kind == "ws" else 401
            assert status == want, f"{door} with credential {token!r}: {status}"


@pytest.mark.parametrize("which", ["expired", "revoked"])
def test_expired_and_revoked_links_open_nothing(routes: list[Door], world: World,
                                                which: str) -> None:
    token = getattr(world, which)
    for door in routes:
        if door.public:
            continue
        status = _knock(world.srv, door, world.fill, token)
        assert status == (403 if door.kind == "ws" else 401), f"{which} link, {door}: {status}"


def test_a_link_for_another_session_opens_nothing_here(routes: list[Door], world: World
                                                       ) -> None:
    for door in routes:
        if door.public:
            continue
        status = _knock(world.srv, door, world.fill, world.link_b)
        want = REVIEWER_OPEN.get((door.method, door.path), 403)
        assert status == want, f"link for session B, {door}: {status}"


def test_a_wrong_account_is_refused_everything_of_the_session(routes: list[Door],
                                                              world: World) -> None:
    with world.srv.client() as c:  # a viewer never connected to is reaped after a minute
        viewer = c.post(f"/api/sessions/{world.fill['session_id']}/viewer").json()
    fill = {**world.fill, "viewer_id": viewer["viewer_id"]}
    tried = 0
    for door in routes:
        if door.public or not (door.params & SCOPED_PARAMS or door.path.startswith(
                "/api/users")):
            continue
        status = _knock(world.srv, door, fill, world.bob)
        assert status == 403, f"clinician bob (nothing shared), {door}: {status}"
        tried += 1
    assert tried >= 20


def test_the_owner_gets_through_the_same_doors(world: World) -> None:
    """The refusals above are about the credential, not broken doors: the owner's own
    token gets answers from the same URLs."""
    srv, a = world.srv, world.fill["session_id"]
    with srv.client() as c:
        for path in (f"/api/sessions/{a}", f"/api/sessions/{a}/series",
                     f"/api/sessions/{a}/agreement", f"/api/sessions/{a}/links",
                     f"/api/sessions/{a}/export/angles.csv", "/api/sessions", "/api/users",
                     f"/api/subjects/{world.fill['subject_id']}"):
            assert c.get(path).status_code == 200, path


#: request bodies that are no request model, and who validates them instead
FREE_FORM_BODIES = {("PUT", "/api/modules/{module_code}/calibration"):
                    "fusion.CalibrationRecord.from_dict (finite and physically plausible)"}


def _numbers(annotation: Any) -> bool:
    return annotation is float or float in get_args(annotation)


def test_every_number_a_door_takes_is_held_finite(tmp_path: Path, world: World) -> None:
    """Every route's JSON body is an ``app.inputs.ApiIn`` model (or named in
    FREE_FORM_BODIES), and each number it takes — body field or query parameter — is
    knocked with NaN: 422 ``finite_number`` naming it, in an answer that is strict JSON
    (once NaN made the validation error unserialisable: 500)."""
    app = create_app(Settings(data_dir=tmp_path / "numbers"))
    knocked = 0
    for ctx in iter_route_contexts(app.routes):
        route, path = ctx.original_route, str(ctx.path)
        if not isinstance(route, APIRoute):
            continue
        for method in sorted(route.methods):
            door = Door("http", method, path)
            headers = {} if door.public else {"Authorization": f"Bearer {world.srv.token}"}
            url = world.srv.url + _url(door, world.fill)
            for param in route.dependant.body_params:
                model = param.field_info.annotation
                # an optional body (``StopIn | None``) is its model
                model = next((a for a in get_args(model) if a is not type(None)), model)
                if not (isinstance(model, type) and issubclass(model, BaseModel)):
                    assert (method, path) in FREE_FORM_BODIES, f"{door}: body {model}"
                    continue
                assert issubclass(model, ApiIn), f"{door}: {model.__name__} is no ApiIn"
                for name, field in model.model_fields.items():
                    if not _numbers(field.annotation):
                        continue
                    body = {**BODIES.get((method, path), {}), name: "__NAN__"}
                    text = json.dumps(body).replace('"__NAN__"', "NaN")
                    r = httpx.request(method, url, content=text, timeout=30, headers={
                        **headers, "Content-Type": "application/json"})
                    _finite_refused(r, door, name)
                    knocked += 1
            for param in route.dependant.query_params:
                if _numbers(param.field_info.annotation):
                    r = httpx.request(method, url, params={param.name: "nan"},
                                      headers=headers, timeout=30)
                    _finite_refused(r, door, param.name)
                    knocked += 1
    assert knocked >= 9


def _finite_refused(r: httpx.Response, door: Door, name: str) -> None:
    assert r.status_code == 422, f"{door} {name}=NaN: {r.status_code} {r.text[:200]}"
    errors = json.loads(r.text)["error"]["detail"]["errors"]
    assert any(e["loc"][-1] == name and e["type"] == "finite_number" for e in errors), \
        f"{door} {name}=NaN: {errors}"


def test_no_door_but_an_upload_takes_a_body_over_the_cap(routes: list[Door], world: World
                                                         ) -> None:
    """A 2 MiB multipart body — the Content-Type that once skipped the cap — to every HTTP
    route but the uploads (``app.upload.UPLOAD_ROUTES``), with a credential that gets past
    the gate: 413 before the route runs (last in this file: on a server without the cap the
    DELETEs would act)."""
    http = {(d.method, d.path) for d in routes if d.kind == "http"}
    assert http >= UPLOAD_ROUTES, "UPLOAD_ROUTES names a route that does not exist"
    token = world.srv.token_for(world.srv.username or "", world.srv.password or "")
    boundary = "routetableboundary"
    body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; "
            f"filename=\"x.bin\"\r\n\r\n").encode() + b"x" * (2 << 20) + \
        f"\r\n--{boundary}--\r\n".encode()
    tried = 0
    for door in routes:
        if door.kind != "http" or (door.method, door.path) in UPLOAD_ROUTES:
            continue
        headers = {"Content-Type": f"multipart/form-data; boundary={boundary}"}
        if not door.public:
            headers["Authorization"] = f"Bearer {token}"
        r = httpx.request(door.method, world.srv.url + _url(door, world.fill), content=body,
                          headers=headers, timeout=30)
        assert r.status_code == 413, f"{door}: {r.status_code} {r.text[:200]}"
        assert r.json()["error"]["code"] == "body_too_large", door
        tried += 1
    assert tried > 40


#: what a clinician gets from the live doors while another clinician's capture runs: that one
#: runs (status, withheld), the suit is busy, which ports exist — and a 403 everywhere else
LIVE_OTHERS = {("GET", "/api/live/status"): 200, ("POST", "/api/live/start"): 409,
               ("POST", "/api/live/connect"): 409, ("GET", "/api/live/ports"): 200}


@pytest.fixture(scope="module")
def live_world(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServerProcess, str]]:
    """A server whose emulated suit the administrator has connected (not recording yet), and
    the token of bob, a clinician nothing is shared with."""
    srv = ServerProcess(tmp_path_factory.mktemp("live-routes") / "data",
                        args=["--emulator"]).start()
    try:
        _, bob = srv.add_user("bob")
        with srv.client() as c:
            connected = c.post("/api/live/connect", json={})
            assert connected.status_code == 201, connected.text
            deadline = time.monotonic() + 30  # the check has the patient's modules to tell
            while not c.get("/api/live/check").json().get("modules"):
                assert time.monotonic() < deadline, "no live frame arrived"
                time.sleep(0.2)
        yield srv, bob
    finally:
        with srv.client() as c:
            c.post("/api/live/stop")
        srv.stop()


def _knock_live_doors(routes: list[Door], srv: ServerProcess, bob: str, running: str | None
                      ) -> None:
    tried = 0
    for door in routes:
        if not door.path.startswith("/api/live"):
            continue
        status, body = _answer(srv, door, {}, bob)
        want = LIVE_OTHERS.get((door.method, door.path), 403)
        assert status == want, f"clinician bob, another's capture, {door}: {status} {body}"
        assert "pelvis" not in body and (running is None or running not in body), \
            f"{door} told bob: {body}"
        tried += 1
    assert tried >= 12, "the live doors were not found in the route table"
    with srv.client(bob) as other:
        assert other.get("/api/live/status").json() == {"active": True, "withheld": True}


def test_another_clinicians_live_capture_is_theirs_alone(routes: list[Door], live_world: Any
                                                         ) -> None:
    """Every live door (walked from the route table), knocked on by a clinician who did not
    connect the suit — before the recording (the patient standing for the check) and while
    it records: the pre-recording check (the patient's per-module motion), the calibration,
    recording, markers, stop, the WebSocket and the 3D view answer 403 and name nothing of
    it; the capture runs on, and its owner still gets through."""
    srv, bob = live_world
    _knock_live_doors(routes, srv, bob, None)  # connected, not recording
    with srv.client() as c:  # the owner: the same doors open, the link still there
        check = c.get("/api/live/check")
        assert check.status_code == 200 and "pelvis" in check.json()["modules"]
        assert c.post("/api/live/calibration", json={"module": "M1"}).status_code == 201
        assert c.delete("/api/live/calibration").status_code == 204
        recording = c.post("/api/live/record", json={})
        assert recording.status_code == 201, recording.text
        running = recording.json()["session_id"]
    _knock_live_doors(routes, srv, bob, running)  # recording
    with srv.client() as c:
        assert c.get("/api/live/status").json()["recording"] is True
        assert c.post("/api/live/stop", json={"keep_connected": True}).json()["session_id"] \
            == running
