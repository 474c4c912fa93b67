"""The 3D view's isolation, on the wire: one viser server per viewer on loopback, reachable
only through the proxy, which checks Origin and principal and drops share-tunnel requests.

Tried here: two viewers of two sessions (different subjects and walks) steered at once, every
byte each receives decoded; a foreign Origin on every WebSocket; no credential, and a second
account's, on the viewer's page, sockets and close; an unknown viewer id; a
ShareUrlRequest sent through the proxy; the viser servers' sockets (bound to 127.0.0.1, refused
on every other interface address of this machine); the body's proportions; the playback export.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import websockets
import zstandard
from _server import ServerProcess, wait_ready

from fusion import synthetic
from fusion.skeleton import BodyDimensions, pose_body
from hardware.device import default_config, device_stream
from hardware.protocol import encode_frame

VISER_PROTOCOL = "viser-v" + __import__("viser").__version__
HEIGHTS = {"A-162": 1.62, "B-191": 1.91}


def decode_viser_frame(data: bytes) -> list[dict[str, Any]]:
    """viser's server → client wire format: sizes, zstd msgpack, aligned binary buffers."""
    inner_len = int.from_bytes(data[:8], "little")
    clen = int.from_bytes(data[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[16:16 + clen],
                                                    max_output_size=inner_len)
    return list(msgspec.msgpack.decode(inner)["messages"])


def _capture(seed: int) -> bytes:
    rec = synthetic.walk(seed=seed, profile="clean").recording
    return b"".join(encode_frame(f) for f in device_stream(rec, default_config("at"),
                                                             loop=False))


@pytest.fixture(scope="module")
def two_sessions(tmp_path_factory: pytest.TempPathFactory) -> Any:
    srv = ServerProcess(tmp_path_factory.mktemp("viewer") / "data").start()
    ids = {}
    with srv.client() as c:
        for (code, height), seed in zip(HEIGHTS.items(), (5, 6), strict=True):
            assert c.post("/api/subjects", json={"code": code, "height_m": height}
                          ).status_code == 201
            r = c.post("/api/sessions", files=[("file", (f"walk{seed}.cap",
                                                         io.BytesIO(_capture(seed))))],
                       data={"subject_code": code})
            assert r.status_code == 202, r.text
            ids[code] = r.json()["id"]
        for sid in ids.values():
            assert wait_ready(c, sid)["state"] == "ready"
    yield srv, ids
    srv.stop()


async def _watch(srv: ServerProcess, viewer: dict[str, Any], times: list[float]
                 ) -> tuple[list[dict[str, Any]], list[float]]:
    """Connect as the browser does, steer through ``times``, return every message received
    and the sample times the control socket answered."""
    msgs: list[dict[str, Any]] = []
    shown: list[float] = []
    url = srv.ws_url + viewer["url"].rstrip("/")
    async with websockets.connect(url, subprotocols=[VISER_PROTOCOL],
                                  origin=srv.url, max_size=None,  # type: ignore[arg-type]
                                  additional_headers=srv.headers) as vs, \
            websockets.connect(srv.ws_url + viewer["control"], origin=srv.url,  # type: ignore[arg-type]
                               additional_headers=srv.headers) as ctl:

        async def read() -> None:
            async for data in vs:
                assert isinstance(data, bytes)
                msgs.extend(decode_viser_frame(data))

        reader = asyncio.create_task(read())
        await ctl.send(json.dumps({"ghost": True, "axes": True}))
        for t in times:
            await ctl.send(json.dumps({"t": t}))
            shown.append(json.loads(await ctl.recv())["t"])
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.5)
        reader.cancel()
    return msgs, shown


def _body_values(msgs: list[dict[str, Any]]) -> tuple[set[tuple[float, ...]],
                                                      list[tuple[float, ...]]]:
    """The body's orientations and the box sizes a viewer was sent."""
    quats = {tuple(np.round(m["wxyz"], 6)) for m in msgs
             if m["type"] == "SetOrientationMessage" and m["name"].startswith("/body/")}
    boxes = [tuple(np.round(m["props"]["dimensions"], 6)) for m in msgs
             if m["type"] == "BoxMessage"]
    return quats, boxes


def test_two_viewers_of_two_sessions_never_receive_each_others_data(two_sessions: Any
                                                                    ) -> None:
    srv, ids = two_sessions
    with srv.client() as c:
        viewers = {code: c.post(f"/api/sessions/{sid}/viewer").json()
                   for code, sid in ids.items()}
    assert viewers["A-162"]["url"] != viewers["B-191"]["url"]
    times = [0.5 * i for i in range(1, 20)]

    async def both() -> list[Any]:
        return list(await asyncio.gather(*(_watch(srv, v, times) for v in viewers.values())))

    (msgs_a, shown_a), (msgs_b, shown_b) = asyncio.run(both())
    quats_a, boxes_a = _body_values(msgs_a)
    quats_b, boxes_b = _body_values(msgs_b)
    assert len(quats_a) > 20 and len(quats_b) > 20  # the poses did change with the cursor
    assert not quats_a & quats_b, "a viewer received the other session's orientations"
    for boxes, code in ((boxes_a, "A-162"), (boxes_b, "B-191")):
        own = BodyDimensions.from_height(HEIGHTS[code])
        other = BodyDimensions.from_height(HEIGHTS[({*HEIGHTS} - {code}).pop()])
        own_sizes = {tuple(np.round(own.box(s)[1], 6)) for s in ("pelvis", "left_thigh",
                                                                  "left_foot")}
        other_sizes = {tuple(np.round(other.box(s)[1], 6)) for s in ("pelvis", "left_thigh",
                                                                    "left_foot")}
        assert own_sizes <= set(boxes), f"{code}: its own body is missing"
        assert not other_sizes & set(boxes), f"{code} received the other subject's body"
    assert shown_a == pytest.approx(times, abs=0.01) and shown_b == pytest.approx(times,
                                                                                 abs=0.01)


def test_foreign_origin_unknown_viewer_and_no_page_are_refused(two_sessions: Any) -> None:
    srv, ids = two_sessions
    with srv.client() as c:
        v = c.post(f"/api/sessions/{ids['A-162']}/viewer").json()
        assert c.get(v["url"]).status_code == 200
        assert c.get(v["url"]).headers["x-frame-options"] == "SAMEORIGIN"
        assert c.get("/viser/not-a-viewer/").status_code == 404
        assert c.post("/api/sessions/nope/viewer").status_code == 404

    async def attempt(path: str, origin: str, protocols: list[str] | None = None,
                      headers: dict[str, str] | None = None) -> int:
        try:
            async with websockets.connect(srv.ws_url + path, origin=origin,  # type: ignore[arg-type]
                                          subprotocols=protocols,  # type: ignore[arg-type]
                                          additional_headers=srv.headers if headers is None
                                          else headers):
                return 101
        except websockets.InvalidStatus as e:
            return int(e.response.status_code)

    viser_path = v["url"].rstrip("/")
    for path, protocols in ((viser_path, [VISER_PROTOCOL]), (v["control"], None),
                            ("/api/live/ws", None)):
        for evil in ("http://evil.example", f"http://127.0.0.1:{srv.port + 1}", "null"):
            assert asyncio.run(attempt(path, evil, protocols)) == 403, (path, evil)
        # the right origin but no credential, or a revoked-looking one
        assert asyncio.run(attempt(path, srv.url, protocols, {})) == 403, path
        assert asyncio.run(attempt(path, srv.url, protocols,
                                   {"Authorization": "Bearer not-a-token"})) == 403, path
    assert asyncio.run(attempt(viser_path, srv.url, [VISER_PROTOCOL])) == 101
    assert asyncio.run(attempt(v["control"], srv.url)) == 101
    assert asyncio.run(attempt("/viser/not-a-viewer", srv.url, [VISER_PROTOCOL])) == 403


def test_another_account_cannot_reach_a_viewer(two_sessions: Any) -> None:
    """The viewer is its principal's: a second, real account (a clinician signed in with its
    own token) gets neither the page nor the sockets, cannot close it, and cannot open a
    viewer of a session that is not shared with it; anonymous requests get 401."""
    srv, ids = two_sessions
    with srv.client() as c:
        v = c.post(f"/api/sessions/{ids['A-162']}/viewer").json()
    _, token = srv.add_user("viewer-other")
    other = {"Authorization": f"Bearer {token}"}
    with srv.client(token) as o, srv.client("") as anonymous:
        assert o.get("/api/auth/me").json()["role"] == "clinician"
        assert o.get(v["url"]).status_code == 403
        assert o.get(v["url"].rstrip("/")).status_code == 403
        assert o.delete(f"/api/viewers/{v['viewer_id']}").status_code == 403
        r = o.post(f"/api/sessions/{ids['A-162']}/viewer")
        assert r.status_code == 403 and r.json()["error"]["code"] == "forbidden", r.text
        assert anonymous.get(v["url"]).status_code == 401
        assert anonymous.post(f"/api/sessions/{ids['A-162']}/viewer").status_code == 401

    async def attempt(path: str, protocols: list[str] | None, headers: dict[str, str]) -> int:
        try:
            async with websockets.connect(srv.ws_url + path, origin=srv.url,
                                          subprotocols=protocols,  # type: ignore[arg-type]
                                          additional_headers=headers):
                return 101
        except websockets.InvalidStatus as e:
            return int(e.response.status_code)

    viser_path = v["url"].rstrip("/")
    for path, protocols in ((viser_path, [VISER_PROTOCOL]), (v["control"], None)):
        assert asyncio.run(attempt(path, protocols, other)) == 403, path
        assert asyncio.run(attempt(path, protocols, srv.headers)) == 101, path
    with srv.client() as c:  # the owner's viewer survived all that
        assert c.get(v["url"]).status_code == 200
        assert c.delete(f"/api/viewers/{v['viewer_id']}").status_code == 204


def test_closing_a_viewer_stops_its_viser_server(two_sessions: Any) -> None:
    srv, ids = two_sessions
    with srv.client() as c:
        v = c.post(f"/api/sessions/{ids['B-191']}/viewer").json()
        assert c.delete(f"/api/viewers/{v['viewer_id']}").status_code == 204
        assert c.get(v["url"]).status_code == 404
        assert c.delete(f"/api/viewers/{v['viewer_id']}").status_code == 404


# ------------------------------------------------------------------ in-process: viser itself

@pytest.fixture(scope="module")
def app_client(tmp_path_factory: pytest.TempPathFactory) -> Any:
    from fastapi.testclient import TestClient

    from app import accounts
    from app.db import Database, migrate
    from app.main import create_app
    from app.settings import Settings

    settings = Settings(data_dir=tmp_path_factory.mktemp("inproc"), seed_demo=True)
    # an administrator made before the first start (as ``gaitdash user add`` would): the demo
    # session is theirs, and the client signs in as them with a bearer token
    migrate(settings.database_url)
    db = Database(settings.database_url)
    password = accounts.generate_password()
    accounts.add_user(db, "inproc-admin", password, role="admin")
    db.dispose()
    with TestClient(create_app(settings)) as client:
        assert client.get("/api/sessions").status_code == 401
        r = client.post("/api/auth/tokens", json={"username": "inproc-admin",
                                                  "password": password})
        assert r.status_code == 201, r.text
        client.headers["Authorization"] = f"Bearer {r.json()['token']}"
        sid = client.get("/api/sessions").json()[0]["id"]
        deadline = time.monotonic() + 120
        while client.get(f"/api/sessions/{sid}").json()["state"] != "ready":
            assert time.monotonic() < deadline
            time.sleep(0.1)
        yield client, sid


def _camera_message() -> bytes:
    from viser import _messages

    msg = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(2.0, -2.0, 1.0), fov=1.0, near=0.01, far=100.0,
        image_height=480, image_width=640, look_at=(0.0, 0.0, 0.5),
        up_direction=(0.0, 0.0, 1.0))
    return bytes(msgspec.msgpack.encode(msg.as_serializable_dict()))


def settings_origin(client: Any) -> str:
    """The origin the in-process app accepts (its bind address: never the client's Host,
    which is ``testserver`` here)."""
    return str(client.app.state.gaitdash.settings.origins[0])


def test_a_share_request_never_reaches_viser(app_client: Any) -> None:
    from viser import _messages

    client, sid = app_client
    v = client.post(f"/api/sessions/{sid}/viewer").json()
    viewer = client.app.state.gaitdash.viewers.get(v["viewer_id"])
    reached: list[str] = []
    connected = threading.Event()
    ws_server = viewer.server._websock_server
    ws_server.register_handler(_messages.ShareUrlRequest, lambda *_: reached.append("share"))
    ws_server.register_handler(_messages.ShareUrlDisconnect,
                               lambda *_: reached.append("disconnect"))
    viewer.server.on_client_connect(lambda _client: connected.set())
    with client.websocket_connect(v["url"].rstrip("/"), subprotocols=[VISER_PROTOCOL],
                                  headers={"origin": settings_origin(client)}) as ws:
        ws.send_bytes(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
        ws.send_bytes(msgspec.msgpack.encode({"type": "ShareUrlDisconnect"}))
        ws.send_bytes(b"\xc1 not msgpack")  # dropped, the pipe stays up
        ws.send_bytes(_camera_message())   # sent after them: proves the pipe delivers
        assert connected.wait(10), "the camera message did not reach viser"
        time.sleep(0.3)
        ws.close(1000)
        deadline = time.monotonic() + 10  # let the proxy finish before the client tears down
        while viewer.connections and time.monotonic() < deadline:
            time.sleep(0.05)
    assert reached == []
    assert viewer.connections == 0


def _listening_addresses(port: int) -> list[str]:
    """Local addresses of listening TCP sockets on ``port`` (from /proc/net/tcp{,6})."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if int(p, 16) == port and state == "0A":  # LISTEN
                raw = bytes.fromhex(addr)
                if len(raw) == 4:
                    found.append(socket.inet_ntop(socket.AF_INET, raw[::-1]))
                else:
                    found.append(socket.inet_ntop(socket.AF_INET6, b"".join(
                        raw[i:i + 4][::-1] for i in range(0, 16, 4))))
    return found


def _other_interface_addresses() -> list[str]:
    """This machine's non-loopback IPv4 addresses: its interfaces' (``ip -o -4 addr``, when
    iproute2 is here) and what its host name resolves to."""
    addrs: set[str] = set()
    try:
        out = subprocess.run(["ip", "-o", "-4", "addr"], capture_output=True, text=True,
                             timeout=5).stdout
        addrs |= {line.split()[3].split("/")[0] for line in out.splitlines()}
    except (OSError, subprocess.TimeoutExpired):
        pass
    with contextlib.suppress(socket.gaierror):
        addrs |= {str(i[4][0]) for i in socket.getaddrinfo(socket.gethostname(), None,
                                                           socket.AF_INET)}
    return sorted(a for a in addrs if not a.startswith("127."))


def test_viser_servers_listen_on_loopback_only(app_client: Any) -> None:
    client, sid = app_client
    v = client.post(f"/api/sessions/{sid}/viewer").json()
    port = client.app.state.gaitdash.viewers.get(v["viewer_id"]).port
    assert _listening_addresses(port) == ["127.0.0.1"]
    with socket.create_connection(("127.0.0.1", port), timeout=2):
        pass
    others = _other_interface_addresses()
    for addr in others:
        with pytest.raises(OSError), socket.create_connection((addr, port), timeout=2):
            pass
    print(f"\nviser port {port}: listening on 127.0.0.1 only; refused on {others or 'no other'}"
          " interface address")


def test_body_hangs_joint_to_joint_with_published_proportions() -> None:
    dims = BodyDimensions.from_height(1.80)
    assert dims.hip_height_m == pytest.approx(0.530 * 1.80)
    upright = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])  # ISB Y → up
    poses = pose_body({s: upright for s in ("pelvis", "left_thigh", "left_shank",
                                            "left_foot", "right_thigh")}, dims)
    assert poses["left_foot"].position[0] == pytest.approx(
        [0.0, 0.05 * 1.80, dims.ankle_height_m], abs=1e-9)  # ankle above the floor, left = +y
    assert poses["right_thigh"].position[0][1] < 0 < poses["left_thigh"].position[0][1]
    assert "right_shank" not in poses and "right_foot" not in poses  # nothing to hang from
    rng = np.random.default_rng(1)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    bent = pose_body({"pelvis": q, "left_thigh": q[::-1], "left_shank": q}, dims)
    thigh = np.linalg.norm(bent["left_shank"].position - bent["left_thigh"].position, axis=1)
    assert thigh == pytest.approx(np.full(50, dims.thigh_m))  # the knee stays on the thigh


def test_playback_export_is_one_offline_html_file(app_client: Any) -> None:
    client, sid = app_client
    r = client.get(f"/api/sessions/{sid}/export/playback.html", params={"t0": 3, "t1": 6})
    assert r.status_code == 200, r.text
    html = r.text
    assert "__VISER_EMBED_DATA__" in html and "attachment" in r.headers["content-disposition"]
    assert "http://" not in html.replace("http://www.w3.org", "")  # nothing fetched remotely
    assert client.get(f"/api/sessions/{sid}/export/playback.html",
                      params={"t0": 50, "t1": 60}).status_code == 422


def test_a_live_viewer_follows_the_emulated_suit(tmp_path: Path) -> None:
    with ServerProcess(tmp_path / "data", args=["--emulator"]) as srv, srv.client() as c:
        assert c.post("/api/live/viewer").status_code == 409  # nothing to follow yet
        assert c.post("/api/live/start", json={}).status_code == 201
        v = c.post("/api/live/viewer").json()
        assert v["live"] and "t0" not in v

        def thigh_poses(msgs: list[dict[str, Any]]) -> set[tuple[float, ...]]:
            return {tuple(np.round(m["wxyz"], 5)) for m in msgs
                    if m["type"] == "SetOrientationMessage" and m["name"] == "/body/left_thigh"}

        async def watch() -> list[dict[str, Any]]:
            """Until the thigh has taken 20 poses (bounded: 60 s, the emulated subject's
            walk comes round every 12 s): the model follows the suit, however fast."""
            msgs: list[dict[str, Any]] = []
            async with websockets.connect(srv.ws_url + v["url"].rstrip("/"),
                                          subprotocols=[VISER_PROTOCOL],
                                          origin=srv.url, max_size=None,  # type: ignore[arg-type]
                                          additional_headers=srv.headers) as vs:
                end = time.monotonic() + 60.0
                while len(thigh_poses(msgs)) < 20 and time.monotonic() < end:
                    with contextlib.suppress(TimeoutError):
                        msgs.extend(decode_viser_frame(await asyncio.wait_for(vs.recv(), 0.5)))
            return msgs

        msgs = asyncio.run(watch())
        c.post("/api/live/stop")
    # the emulator walks: the live model takes ≥ 20 distinct poses
    assert len(thigh_poses(msgs)) >= 20, len(thigh_poses(msgs))
