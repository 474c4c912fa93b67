"""The attack's smaller findings, each against a real server (what was tried is in each test's
docstring)."""

from __future__ import annotations

import asyncio
import contextlib
import io
import os
import re
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets
from _server import ServerProcess, synthetic_capture, upload_walk, wait_ready

VISER_PROTOCOL = "viser-v" + __import__("viser").__version__


@dataclass
class World:
    srv: ServerProcess
    session: str


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Iterator[World]:
    # the refusal tests below upload more than the default 60 files per 10 minutes
    srv = ServerProcess(tmp_path_factory.mktemp("small") / "data",
                        env={"GAITDASH_UPLOAD_RATE": "1000/600"}).start()
    try:
        with srv.client() as c:
            session = upload_walk(c)
        yield World(srv, session)
    finally:
        srv.stop()


@pytest.mark.parametrize("path", ["/", "/static/js/main.js", "/vendor/plotly.min.js",
                                  "/api/health"])
def test_head_answers_like_get(world: World, path: str) -> None:
    """``HEAD /`` once answered 401 (the gate knew only GET as public, and the routes took no
    HEAD); now every HEAD is its GET without the body: same status and headers."""
    url = world.srv.url + path
    get, head = httpx.get(url), httpx.head(url)
    assert head.status_code == get.status_code == 200, (head.status_code, head.text)
    assert head.content == b""
    for name in ("content-type", "content-length", "content-security-policy"):
        assert head.headers.get(name) == get.headers.get(name), name


def test_head_of_a_private_route_is_refused_like_its_get(world: World) -> None:
    url = f"{world.srv.url}/api/sessions/{world.session}"
    assert httpx.head(url).status_code == httpx.get(url).status_code == 401
    headers = world.srv.headers
    assert httpx.head(url, headers=headers).status_code == 200


def _upload_named(c: httpx.Client, name: str, data: bytes) -> httpx.Response:
    """A multipart upload whose file name goes on the wire byte for byte (httpx would
    percent-encode control characters)."""
    b = "namesboundary"
    body = (f"--{b}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"{name}\"\r\n"
            "Content-Type: application/octet-stream\r\n\r\n").encode() + data + \
        f"\r\n--{b}--\r\n".encode()
    return c.post("/api/sessions", content=body,
                  headers={"Content-Type": f"multipart/form-data; boundary={b}"})


def _download_name(r: httpx.Response) -> str:
    from urllib.parse import unquote

    cd = r.headers["content-disposition"]
    if "filename*=" in cd:
        return unquote(cd.split("filename*=", 1)[1].split("''", 1)[1].split(";")[0])
    return cd.split('filename="', 1)[1].split('"', 1)[0]


@pytest.mark.parametrize(("name", "shown"), [
    ("evil\u202epac.exe", "evilpac.exe"),  # right-to-left override: "evilexe.cap" on screen
    ("a\u200bb\u2066c\u0007d\u2069.cap", "abcd.cap"),  # zero width, isolate, bell
    ("\u202e\u200f.cap", ".cap"),
    ("\u202e", "upload"),
])
def test_upload_names_lose_their_bidi_and_control_characters(world: World, name: str,
                                                             shown: str) -> None:
    """An upload named ``evil\\u202Epac.exe`` was listed as "evilexe.cap" and downloaded as
    ``.exe``: now bidi overrides and isolates, zero-width and other format and control
    characters are dropped from a name on the way in, and from a stored one when it is shown
    or downloaded."""
    with world.srv.client() as c:
        r = _upload_named(c, name, synthetic_capture(0))
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        assert r.json()["source_filename"] == shown
        assert next(s for s in c.get("/api/sessions").json()
                    if s["id"] == sid)["source_filename"] == shown
        assert _download_name(c.get(f"/api/sessions/{sid}/export/raw")) == shown
        wait_ready(c, sid)
        assert c.delete(f"/api/sessions/{sid}").status_code == 204


def test_a_stored_name_with_an_override_is_shown_and_downloaded_clean(world: World) -> None:
    from app.db import Database
    from app.models import Session

    with world.srv.client() as c:
        r = c.post("/api/sessions", files=[("file", ("plain.cap",
                                                     io.BytesIO(synthetic_capture(0))))])
        sid = r.json()["id"]
        wait_ready(c, sid)
    db = Database(f"sqlite:///{world.srv.data_dir / 'gaitdash.db'}")
    try:
        with db.session() as s:
            sess = s.get(Session, sid)
            assert sess is not None
            sess.source_filename = "evil\u202epac.exe"  # as the old server stored it
    finally:
        db.dispose()
    with world.srv.client() as c:
        assert c.get(f"/api/sessions/{sid}").json()["source_filename"] == "evilpac.exe"
        assert _download_name(c.get(f"/api/sessions/{sid}/export/raw")) == "evilpac.exe"
        assert c.delete(f"/api/sessions/{sid}").status_code == 204


@pytest.mark.parametrize("ending", [b"", b"\r\n", b"\r\n--cutboundary", b"\r\n--cutbound"])
def test_a_multipart_body_without_its_closing_boundary_is_refused(world: World,
                                                                  ending: bytes) -> None:
    """A complete capture in a body cut off before its closing boundary was analysed as if
    whole: now 400 ``incomplete_upload`` and nothing stored (the same body closed properly
    is accepted)."""
    b = "cutboundary"
    head = (f"--{b}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"cut.cap\"\r\n"
            "Content-Type: application/octet-stream\r\n\r\n").encode() + synthetic_capture(0)
    headers = {"Content-Type": f"multipart/form-data; boundary={b}"}
    with world.srv.client() as c:
        before = {s["id"] for s in c.get("/api/sessions").json()}
        r = c.post("/api/sessions", content=head + ending, headers=headers)
        assert r.status_code == 400, r.text
        assert r.json()["error"]["code"] == "incomplete_upload"
        assert "closing boundary" in r.json()["error"]["message"]
        assert {s["id"] for s in c.get("/api/sessions").json()} == before
        ok = c.post("/api/sessions", content=head + f"\r\n--{b}--\r\n".encode(),
                    headers=headers)
        assert ok.status_code == 202, ok.text
        wait_ready(c, ok.json()["id"])
        assert c.delete(f"/api/sessions/{ok.json()['id']}").status_code == 204
    assert not any((world.srv.data_dir / "tmp").iterdir())


def _listening_ports(pid: int) -> set[int]:
    """TCP ports process ``pid`` listens on (its socket inodes matched in /proc/net/tcp*):
    the viser servers it runs, beside its own HTTP port."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        with contextlib.suppress(OSError):
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            cells = line.split()
            if cells[3] == "0A" and cells[9] in inodes:  # LISTEN
                ports.add(int(cells[1].rsplit(":", 1)[1], 16))
    return ports


def test_concurrent_viewer_opens_stay_within_the_cap(world: World) -> None:
    """30 viewer opens at once by one account once left 13 viser servers running against a
    cap of 8 (the count was read, then every thread started a server): now each open
    reserves its slot under the hub's lock first. Tried: 30 simultaneous opens; the viser
    servers counted by the server process's listening sockets; one closed, one opened again;
    a viewer its page has reached (a tab left open elsewhere) still gives way to a new one."""
    cap, tries = 8, 30
    url = f"/api/sessions/{world.session}/viewer"
    own_port = {world.srv.port}
    assert world.srv.proc is not None
    pid = world.srv.proc.pid
    before = _listening_ports(pid) - own_port
    start = threading.Barrier(tries)

    def open_one(_: int) -> httpx.Response:
        with world.srv.client() as c:
            start.wait()
            return c.post(url)

    with ThreadPoolExecutor(tries) as pool:
        answers = list(pool.map(open_one, range(tries)))
    made = [r.json()["viewer_id"] for r in answers if r.status_code == 201]
    refused = [r for r in answers if r.status_code != 201]
    running = _listening_ports(pid) - own_port - before
    assert len(made) == cap and len(running) == cap, ([r.status_code for r in answers],
                                                      running)
    for r in refused:
        assert r.status_code == 429, r.text
        assert r.json()["error"]["code"] == "too_many_viewers"
        assert f"at most {cap} 3D views" in r.json()["error"]["message"]
        assert int(r.headers["retry-after"]) >= 1
    with world.srv.client() as c:
        for vid in made:  # every viewer answered is alive: none was closed for another
            assert c.get(f"/viser/{vid}/").status_code == 200
        assert c.delete(f"/api/viewers/{made[0]}").status_code == 204
        again = c.post(url)
        assert again.status_code == 201, again.text
        made[0] = again.json()["viewer_id"]
        assert c.post(url).status_code == 429

        async def reach(vid: str) -> None:  # as the page does: its scene's WebSocket
            async with websockets.connect(
                    f"{world.srv.ws_url}/viser/{vid}", origin=world.srv.url,  # type: ignore[arg-type]
                    subprotocols=[VISER_PROTOCOL],
                    additional_headers=world.srv.headers) as ws:
                await ws.recv()

        asyncio.run(reach(made[3]))
        newest = c.post(url)
        assert newest.status_code == 201, newest.text
        assert c.get(f"/viser/{made[3]}/").status_code == 404  # the reached one gave way
        made[3] = newest.json()["viewer_id"]
        for vid in made:
            assert c.delete(f"/api/viewers/{vid}").status_code == 204
    assert _listening_ports(pid) - own_port == before


FORGED = "evil.example:8000"  # what a rebinding page or a careless proxy puts in Host


def _ws_handshake(srv: ServerProcess, path: str, host: str, origin: str) -> int:
    """The HTTP status of a WebSocket handshake sent byte for byte (a client library would
    write its own Host)."""
    import base64
    import socket

    key = base64.b64encode(os.urandom(16)).decode()
    request = (f"GET {path} HTTP/1.1\r\nHost: {host}\r\nOrigin: {origin}\r\n"
               "Upgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Authorization: {srv.headers['Authorization']}\r\n\r\n")
    with socket.create_connection(("127.0.0.1", srv.port), timeout=30) as s:
        s.sendall(request.encode())
        status = s.makefile("rb").readline().decode()
    return int(status.split()[1])


def test_the_allowed_origin_is_not_taken_from_the_host_header(world: World) -> None:
    """The Origin check compared the Origin with ``scheme://<Host header>``, so a request
    naming another host in both (DNS rebinding, a proxy passing any Host) was taken for this
    site's own page. Now the allowed origins come from the bind address (or the public
    origin). Tried with Host and Origin both forged: the cookie sign-in, a cookie-borne
    change with its CSRF token, a WebSocket handshake, a review link's URL; and, as the
    control, the loopback equivalents ``localhost`` and ``127.0.0.1`` of this bind."""
    srv = world.srv
    forged = {"Host": FORGED, "Origin": f"http://{FORGED}"}
    creds = {"username": srv.username, "password": srv.password}
    login = httpx.post(f"{srv.url}/api/auth/login", json=creds, headers=forged, timeout=30)
    assert login.status_code == 403, login.text
    assert login.json()["error"]["code"] == "foreign_origin"
    assert "set-cookie" not in login.headers
    for name in ("127.0.0.1", "localhost"):
        own = f"{name}:{srv.port}"
        ok = httpx.post(f"{srv.url}/api/auth/login", json=creds, timeout=30,
                        headers={"Host": own, "Origin": f"http://{own}"})
        assert ok.status_code == 200, (name, ok.text)
    csrf = ok.json()["csrf"]
    markers = f"/api/sessions/{world.session}/markers"
    with httpx.Client(base_url=srv.url, timeout=30, cookies=ok.cookies) as page:
        refused = page.post(markers, json={"t_s": 1.0}, headers={**forged, "X-CSRF-Token": csrf})
        assert refused.status_code == 403, refused.text
        assert refused.json()["error"]["code"] == "foreign_origin"
        made = page.post(markers, json={"t_s": 1.0, "label": "origin"},
                         headers={"X-CSRF-Token": csrf, "Origin": f"http://localhost:{srv.port}"})
        assert made.status_code == 201, made.text
    with srv.client() as c:
        mark = next(m for m in made.json()["events"] if m.get("label") == "origin")
        assert c.delete(f"{markers}/{mark['id']}").status_code == 200
        link = c.post(f"/api/sessions/{world.session}/links", json={"expires_in_hours": 1},
                      headers={"Host": FORGED})
        assert link.status_code == 201, link.text
        assert link.json()["url"].startswith(f"http://127.0.0.1:{srv.port}/"), link.json()
        assert c.delete(f"/api/links/{link.json()['id']}").status_code in (200, 204)
    assert _ws_handshake(srv, "/api/live/ws", FORGED, f"http://{FORGED}") == 403
    assert _ws_handshake(srv, "/api/live/ws", f"localhost:{srv.port}",
                         f"http://localhost:{srv.port}") == 101


def test_the_allowed_origins_of_a_bind() -> None:
    from app.origins import allowed_origins
    from app.settings import Settings

    assert allowed_origins("127.0.0.1", 8000) == ("http://127.0.0.1:8000",
                                                  "http://localhost:8000")
    assert allowed_origins("::1", 80) == ("http://[::1]", "http://localhost")
    assert allowed_origins("10.0.0.5", 8000) == ("http://10.0.0.5:8000",)
    assert allowed_origins("0.0.0.0", 8000, "https://Gait.Example.org/") == (
        "https://gait.example.org",)
    with pytest.raises(ValueError, match="GAITDASH_PUBLIC_ORIGIN"):
        Settings(data_dir=Path("/nonexistent"), host="0.0.0.0", allow_remote=True)


def _stray(text: str) -> str | None:
    """What is wrong with the start of an error text, if anything: a leading quote or
    placeholder (``'/etc/passwd' is not …``, ``<text>: …``), a prefix said twice
    (``mapping: mapping: …``), a ``"…": `` prefix, a bare quoted key as the whole reason
    (a ``KeyError``'s own text), a ``?`` standing for a name."""
    if text[:1] in "'\"`<":
        return "starts with a quote or placeholder"
    if re.match(r'^"[^"]*": ', text):
        return 'a "…": prefix'
    if re.match(r"^([^:]{1,60}): \1: ", text):
        return "a prefix said twice"
    if "<text>" in text:
        return "a <text> placeholder"
    if re.search(r": '[^' ]*'$", text):
        return "a bare quoted key as the reason"
    if re.search(r"\s\?:", text):
        return "a ? for a name"
    return None


def _texts(value: object, where: str = "") -> Iterator[tuple[str, str]]:
    if isinstance(value, str):
        yield where, value
    elif isinstance(value, dict):
        for k, v in value.items():
            if k not in ("code", "column", "errors"):  # ids, a cell's own name, echoed input
                yield from _texts(v, f"{where}.{k}")
    elif isinstance(value, list):
        for k, v in enumerate(value):
            yield from _texts(v, f"{where}[{k}]")


def test_error_messages_start_with_what_is_wrong(world: World) -> None:
    """Error messages began with a stray prefix: ``mapping: mapping: …`` (the importer's
    reason already said "mapping: "), ``'/etc/passwd' is not a serial port …``, "not a
    calibration record: 'created'" (a KeyError's text), "implausible calibration of ?", and a
    file-less import error read ``<text>: …``. Tried: a bad file per importer, a bad
    mapping (as a field and as an Xsens target), a sidecar missing a key, a bad port, two
    bad calibrations; every text of each answer (message and detail) is walked."""
    import json

    from app.importers import ImportFormatError

    assert str(ImportFormatError("no data")) == "no data"
    assert str(ImportFormatError("bad cell", line=3)) == "line 3: bad cell"
    xs = ("// Update Rate: 100.0Hz\nPacketCounter\tAcc_X\tAcc_Y\tAcc_Z\n"
          + "".join(f"{k:05d}\t0.1\t0.2\t9.8\n" for k in range(300))).encode()
    cap = synthetic_capture(0)
    uploads: list[tuple[list[tuple[str, bytes]], dict[str, str]]] = [
        ([("walk.csv", b"time_s,M1_gyr_x_rad_s\n0.0,abc\n")], {}),
        ([("notes.dat", b"hello, world\n")], {}),
        ([("x.gaitdash.zip", b"PK\x03\x04" + bytes(40))], {}),
        ([("w.cap", cap), ("w.cap.json", b'{"format_version": 1}')], {}),
        ([("w.cap", cap)], {"mapping": json.dumps({"00B40001": "left_elbow"})}),
        ([("w.cap", cap)], {"mapping": "{not json"}),
        ([("S_00B40005.txt", xs)], {"format": "xsens",
                                    "mapping": json.dumps({"00B40005": "elbow"})}),
        ([("S_00B40005.txt", xs), ("S_00B40006.txt", xs)],
         {"format": "xsens", "mapping": json.dumps({"00B40005": "pelvis",
                                                    "00B40006": "pelvis"})}),
    ]
    answers = []
    with world.srv.client() as c:
        before = {s["id"] for s in c.get("/api/sessions").json()}
        for files, fields in uploads:
            answers.append(c.post("/api/sessions", data=fields, files=[
                ("file", (n, io.BytesIO(b))) for n, b in files]))
        assert {s["id"] for s in c.get("/api/sessions").json()} == before
        answers.append(c.post("/api/live/connect", json={"port": "/etc/passwd"}))
        answers.append(c.put("/api/modules/M1/calibration", json={
            "module": "M1", "hard_iron": [0, 0, 0], "soft_iron": [[1, 0, 0], [0, 1, 0],
                                                                  [0, 0, 1]],
            "field_norm": 50, "dip_deg": 60}))  # no "created"
        answers.append(c.put("/api/modules/M1/calibration", json={"hard_iron": 1e9}))
    found = []
    for r in answers:
        assert 400 <= r.status_code < 500, r.text
        for where, text in _texts(r.json()):
            why = _stray(text)
            if why:
                found.append(f"{r.request.url.path} {where}: {why}: {text[:90]!r}")
    assert not found, "\n".join(found)


def _csv_at(times: list[float] | None = None, n: int = 200) -> bytes:
    """The corpus' two-module CSV (200 Hz synthetic walk), its first ``n`` rows, optionally
    with other timestamps."""
    from test_bad_files import csv, lines, table

    t = table(n)
    rows = lines(t)
    if times is not None:  # written in full: the corpus writes six decimals
        rows = [",".join([repr(float(x)), *r.split(",")[1:]])
                for x, r in zip(times, rows, strict=True)]
    return csv(rows=rows)


def _short_capture(data_frames: int) -> bytes:
    from test_bad_files import frames

    from hardware.frames import DataFrame
    from hardware.protocol import encode_frame

    fs = frames()
    last = [k for k, f in enumerate(fs) if isinstance(f, DataFrame)][data_frames - 1]
    return b"".join(encode_frame(f) for f in fs[:last + 1])


def _stored_files(data_dir: Path) -> set[Path]:
    return {p for p in (data_dir / "artifacts").rglob("*") if p.is_file()} | \
        {p for p in (data_dir / "tmp").rglob("*") if p.is_file()}


@pytest.mark.parametrize(("name", "make", "fields", "why"), [
    ("two.csv", lambda: _csv_at(n=2), {}, "2 samples cover 0.01 s; the analysis needs at "
     "least 1 s"),
    ("almost.csv", lambda: _csv_at(n=199), {}, "199 samples cover 0.995 s"),
    ("huge.csv", lambda: _csv_at([1e300 * (k + 1) for k in range(400)], 400), {},
     "timestamps reach 4e+302 s, beyond any clock"),
    ("last.csv", lambda: _csv_at([k * 0.005 for k in range(399)] + [1e300], 400), {},
     "timestamps reach 1e+300 s"),
    ("ms.csv", lambda: _csv_at([k * 5.0 for k in range(400)], 400), {},
     "5 s apart (0.2 Hz), outside the 10–10000 Hz of any IMU recording: are the times in "
     "milliseconds?"),
    ("two.cap", lambda: _short_capture(2), {}, "2 samples cover 0.05 s"),
    ("S_00B40007.txt", lambda: (
        "// Update Rate: 100.0Hz\nPacketCounter\tAcc_X\tAcc_Y\tAcc_Z\tQuat_q0\tQuat_q1\t"
        "Quat_q2\tQuat_q3\n" + "".join(f"{k:05d}\t0.1\t0.2\t9.8\t1\t0\t0\t0\n"
                                       for k in range(5))).encode(),
     {"format": "xsens", "mapping": '{"00B40007": "pelvis"}'}, "5 samples cover 0.05 s"),
])
def test_an_upload_that_can_only_fail_is_refused(world: World, name: str, make: Any,
                                                 fields: dict[str, str], why: str) -> None:
    """Uploads the analysis could only fail on or make nothing of — two samples, timestamps
    near 1e300 — were accepted (202) and left a session that failed or showed nothing. Now
    422 ``bad_file`` naming the file, the module and why, and nothing stored: no session, no
    file. Tried per format (CSV, capture, Xsens): too few samples for the 1 s the analysis
    aligns on (199 rows at 200 Hz included), timestamps near 1e300 (all, or one), a time
    column in milliseconds."""
    with world.srv.client() as c:
        before = {s["id"] for s in c.get("/api/sessions").json()}
        files = _stored_files(world.srv.data_dir)
        r = c.post("/api/sessions", data=fields, files=[("file", (name, io.BytesIO(make())))])
        assert r.status_code == 422, r.text
        err = r.json()["error"]
        assert err["code"] == "bad_file"
        assert err["message"].startswith(f"{name}: M1 (pelvis): ") and why in err["message"], err
        assert err["detail"]["file"] == name
        assert {s["id"] for s in c.get("/api/sessions").json()} == before
    assert _stored_files(world.srv.data_dir) == files


def test_one_second_of_samples_is_enough(world: World) -> None:
    """The bound's other side: 200 rows at 200 Hz (1 s) are an upload like any other."""
    with world.srv.client() as c:
        r = c.post("/api/sessions", files=[("file", ("second.csv", io.BytesIO(_csv_at())))])
        assert r.status_code == 202, r.text
        assert wait_ready(c, r.json()["id"])["state"] == "ready"
        assert c.delete(f"/api/sessions/{r.json()['id']}").status_code == 204
