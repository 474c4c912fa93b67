"""Signing in, against a real server: the first start's random password, the page's cookie and
its CSRF token, bearer tokens, sign-out, password changes, disabled accounts, and throttling.

Tried: a cookie-borne change with no CSRF header, a wrong one, a right one from a foreign
Origin; a sign-in posted from another site; guessing passwords past the limit (the right one
is refused too until the window passes), spraying many user names from one address; a token
after sign-out, after a password change, after the account was disabled from the command
line (its open WebSocket is cut by the sweeper); the database and log searched for any
password or token in clear; the audit log read back after sign-ins, refusals, sign-outs, a
password change and a guessing run (the throttle's refusals leave no rows, typed unknown names
are not written).
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import websockets
from _server import GAITDASH, ServerProcess

CSRF = "X-CSRF-Token"


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    server = ServerProcess(tmp_path_factory.mktemp("auth") / "data").start()
    yield server
    server.stop()


def _login(srv: ServerProcess, username: str, password: str,
           **headers: str) -> tuple[httpx.Client, httpx.Response]:
    """Sign in as the page does; a client (not yet opened) holding the cookie it got."""
    r = httpx.post(f"{srv.url}/api/auth/login", json={"username": username,
                                                        "password": password},
                   headers=headers, timeout=30)
    return httpx.Client(base_url=srv.url, timeout=30, cookies=r.cookies), r


def test_first_start_prints_a_random_password_once_and_no_default_works(
        tmp_path: Path) -> None:
    server = ServerProcess(tmp_path / "data").start()
    try:
        log = server.log.read_text()
        assert log.count("password:") == 1 and server.username == "admin"
        assert server.password is not None and len(server.password) >= 20
        for guess in ("admin", "password", "gaitdash", "changeme"):
            assert httpx.post(f"{server.url}/api/auth/tokens", json={
                "username": "admin", "password": guess}).status_code == 401
        server.stop()
        server.start()  # the second start prints no password: the account exists
        assert server.log.read_text().count("password:") == 1
        with server.client() as c:
            assert c.get("/api/auth/me").json()["role"] == "admin"
        db_bytes = (server.data_dir / "gaitdash.db").read_bytes()
        assert server.password.encode() not in db_bytes, "a password stored in clear"
        assert server.token is not None and server.token.encode() not in db_bytes
    finally:
        server.stop()


def test_cookie_sign_in_is_httponly_samesite_and_me_gives_the_csrf_token(
        srv: ServerProcess) -> None:
    assert srv.password is not None
    c, r = _login(srv, srv.username or "", srv.password)
    with c:
        assert r.status_code == 200, r.text
        cookie = r.headers["set-cookie"]
        assert cookie.startswith("gaitdash_auth=")
        low = cookie.lower()
        assert "httponly" in low and "samesite=strict" in low and "path=/" in low
        assert "secure" not in low  # plain http on loopback: a Secure cookie would be lost
        me = c.get("/api/auth/me").json()
        assert me["role"] == "admin" and me["username"] == "admin"
        assert me["csrf"] == r.json()["csrf"] and len(me["csrf"]) == 64


def test_cookie_changes_need_the_csrf_header_and_this_origin(srv: ServerProcess) -> None:
    assert srv.password is not None
    c, r = _login(srv, srv.username or "", srv.password)
    csrf = r.json()["csrf"]
    with c:
        no_header = c.post("/api/subjects", json={"code": "CSRF-1"})
        assert no_header.status_code == 403
        assert no_header.json()["error"]["code"] == "csrf"
        assert no_header.json()["error"]["message"] == (
            "refused: a change made with the sign-in cookie needs the page's X-CSRF-Token "
            "header (reload the page)")
        wrong = c.post("/api/subjects", json={"code": "CSRF-1"}, headers={CSRF: "0" * 64})
        assert wrong.status_code == 403 and wrong.json()["error"]["code"] == "csrf"
        foreign = c.post("/api/subjects", json={"code": "CSRF-1"},
                         headers={CSRF: csrf, "Origin": "https://evil.example"})
        assert foreign.status_code == 403
        assert foreign.json()["error"]["code"] == "foreign_origin"
        ok = c.post("/api/subjects", json={"code": "CSRF-1"},
                    headers={CSRF: csrf, "Origin": srv.url})
        assert ok.status_code == 201, ok.text
        assert c.get("/api/subjects").status_code == 200  # reading needs no header
    with srv.client() as bearer:  # a bearer token is no ambient credential: no CSRF
        assert bearer.post("/api/subjects", json={"code": "CSRF-2"}).status_code == 201


def test_a_sign_in_posted_from_another_site_is_refused(srv: ServerProcess) -> None:
    assert srv.password is not None
    c, r = _login(srv, srv.username or "", srv.password, Origin="https://evil.example")
    with c:
        assert r.status_code == 403 and r.json()["error"]["code"] == "foreign_origin"
        assert "set-cookie" not in r.headers


def test_sign_out_revokes_the_cookie_and_the_token(srv: ServerProcess) -> None:
    assert srv.password is not None
    c, r = _login(srv, srv.username or "", srv.password)
    with c:
        csrf = r.json()["csrf"]
        assert c.post("/api/auth/logout", headers={CSRF: csrf}).status_code == 204
        assert c.cookies.get("gaitdash_auth") is None  # cleared in the browser …
        stolen = r.cookies["gaitdash_auth"]
    again = httpx.get(f"{srv.url}/api/sessions", cookies={"gaitdash_auth": stolen})
    assert again.status_code == 401  # … and dead on the server: a copy opens nothing
    assert again.json()["error"]["code"] == "credential_invalid"
    token = srv.token_for(srv.username or "", srv.password)
    with srv.client(token) as t:
        assert t.get("/api/sessions").status_code == 200
        assert t.post("/api/auth/logout").status_code == 204
        assert t.get("/api/sessions").status_code == 401


def test_password_change_revokes_the_other_sign_ins(srv: ServerProcess) -> None:
    password, token = srv.add_user("dora")
    other = srv.token_for("dora", password)
    with srv.client(token) as c:
        short = c.post("/api/auth/password", json={"current_password": password,
                                                   "new_password": "short"})
        assert short.status_code == 422 and "12 characters" in short.json()["error"]["message"]
        wrong = c.post("/api/auth/password", json={"current_password": "not-it-at-all",
                                                   "new_password": "a-new-long-password"})
        assert wrong.status_code == 403 and wrong.json()["error"]["code"] == "wrong_password"
        assert c.get("/api/auth/me").status_code == 200  # a typo ends no sign-in
        assert c.post("/api/auth/password", json={
            "current_password": password, "new_password": "a-new-long-password"}
        ).status_code == 204
        assert c.get("/api/auth/me").status_code == 200  # the one changing it stays in
    with srv.client(other) as o:
        assert o.get("/api/auth/me").status_code == 401
    assert srv.token_for("dora", "a-new-long-password")
    log = srv.log.read_text()
    assert password not in log and "a-new-long-password" not in log


def _audit_lines(server: ServerProcess, *args: str) -> list[list[str]]:
    """``gaitdash data audit`` of the server's data, each line split into its fields."""
    done = subprocess.run([str(GAITDASH), "data", "audit", "--data-dir", str(server.data_dir),
                           "--limit", "0", *args], capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    return [line.split() for line in done.stdout.splitlines()]


def test_sign_ins_refusals_sign_outs_and_password_changes_are_audited(
        srv: ServerProcess) -> None:
    since = time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime(time.time() - 1))
    password, token = srv.add_user("fay")  # an API token: a sign-in via=token
    with srv.client(token) as t:
        fay = t.get("/api/auth/me").json()["id"]
        assert t.post("/api/auth/password", json={"current_password": "not-her-password",
                                                  "new_password": "fays-new-password"}
                      ).status_code == 403
        assert t.post("/api/auth/password", json={"current_password": password,
                                                  "new_password": "fays-new-password"}
                      ).status_code == 204
    c, r = _login(srv, "fay", "fays-new-password")
    with c:
        assert r.status_code == 200
        assert c.post("/api/auth/logout", headers={CSRF: r.json()["csrf"]}).status_code == 204
    assert _login(srv, "fay", "a-wrong-password")[1].status_code == 401
    assert _login(srv, "my-password-typed-here", "x")[1].status_code == 401
    lines = _audit_lines(srv, "--since", since)
    mine = [ln for ln in reversed(lines) if ln[1] == fay]  # oldest first
    got = [(ln[2], *sorted(f for f in ln[4:] if f.startswith(("via=", "result=", "change=")))
            ) for ln in mine]
    assert got == [("sign_in", "result=ok", "via=token"),
                   ("sign_in", "result=refused", "via=password_change"),
                   ("account", "change=password"),
                   ("sign_in", "result=ok", "via=cookie"),
                   ("sign_out",),
                   ("sign_in", "result=refused", "via=cookie")]
    assert all(ln[-1] == "from=127.0.0.1" for ln in mine)
    unknown = [ln for ln in lines if ln[1] == "unknown"]
    assert len(unknown) == 1 and "result=refused" in unknown[0]
    assert not any("my-password-typed-here" in " ".join(ln) for ln in lines)


def test_disabling_an_account_from_the_command_line_cuts_its_open_socket(
        srv: ServerProcess) -> None:
    _, token = srv.add_user("eve")

    async def watch() -> tuple[int, float]:
        async with websockets.connect(f"{srv.ws_url}/api/live/ws",
                                      additional_headers={"Authorization": f"Bearer {token}"}
                                      ) as ws:
            await ws.recv()
            cmd = [str(GAITDASH), "user", "disable", "eve", "--data-dir", str(srv.data_dir)]
            done = await asyncio.to_thread(subprocess.run, cmd, capture_output=True,
                                           text=True, check=False)
            assert done.returncode == 0, done.stderr
            t0 = time.monotonic()
            try:
                while True:
                    await ws.recv()
                    await ws.send("ack")
            except websockets.ConnectionClosed as e:
                assert e.rcvd is not None
                return e.rcvd.code, time.monotonic() - t0

    code, after_s = asyncio.run(asyncio.wait_for(watch(), 30))
    assert code == 4401 and after_s < 5.0
    with srv.client(token) as c:
        assert c.get("/api/sessions").status_code == 401
    assert httpx.post(f"{srv.url}/api/auth/tokens", json={"username": "eve", "password": "x"}
                      ).status_code == 401


def test_roles_reviewers_and_clinicians_cannot_manage_accounts(srv: ServerProcess) -> None:
    _, token = srv.add_user("finn")
    with srv.client(token) as c:
        r = c.get("/api/users")
        assert r.status_code == 403 and r.json()["error"]["code"] == "admin_only"
        assert c.post("/api/users", json={"username": "x1"}).status_code == 403
    with srv.client() as admin:
        me = admin.get("/api/auth/me").json()
        own = admin.patch(f"/api/users/{me['username']}", json={"disabled": True})
        assert own.status_code == 409  # never locks the last door on itself
        made = admin.post("/api/users", json={"username": "gina"})
        assert made.status_code == 201 and len(made.json()["password"]) >= 20
        dup = admin.post("/api/users", json={"username": "gina"})
        assert dup.status_code == 409


def test_guessing_is_throttled_per_user_name_and_per_address(tmp_path: Path) -> None:
    """3 failures per name and 12 per address within the window, then 429 — the right
    password too. The window is 15 s, so the 13 password checks of a phase fit in it however
    busy the machine (with 4 s, 13 argon2 checks on a loaded 2-core machine outlasted it);
    its end is waited for: the right password is tried until it is let in, and the spray
    starts once the window has passed the name's last failure (the address still counts
    those until then)."""
    window_s = 15
    server = ServerProcess(tmp_path / "data",
                           env={"GAITDASH_LOGIN_FAILURES": f"3/{window_s}"}).start()
    try:
        assert server.password is not None
        url = f"{server.url}/api/auth/tokens"
        for _ in range(3):
            assert httpx.post(url, json={"username": "admin", "password": "guess-guess"}
                              ).status_code == 401
        last_failure = time.monotonic()  # the server counted it before it answered
        limited = httpx.post(url, json={"username": "admin", "password": server.password})
        assert limited.status_code == 429  # the right password too: guessing is over
        assert limited.json()["error"]["code"] == "too_many_failures"
        assert 1 <= int(limited.headers["retry-after"]) <= window_s
        assert limited.json()["error"]["message"].startswith(
            "too many failed sign-ins: try again in ")
        deadline = time.monotonic() + window_s + 60
        while (r := httpx.post(url, json={"username": "admin", "password": server.password})
               ).status_code == 429:  # a refusal while limited counts as no failure
            assert time.monotonic() < deadline, "still limited long after the window"
            time.sleep(min(1.0, float(r.headers.get("retry-after", "1"))))
        assert r.status_code == 201, r.text
        while time.monotonic() < last_failure + window_s + 0.5:  # the address forgets them
            time.sleep(0.25)
        # one address spraying many names: 4 × 3 failures, then every name is refused
        for i in range(12):
            r = httpx.post(url, json={"username": f"user{i}", "password": "guess-guess"})
            assert r.status_code == 401, (i, r.text)
        r = httpx.post(url, json={"username": "admin", "password": server.password})
        assert r.status_code == 429
        # the log holds each refusal the throttle let through, none of the 429s, and no name
        # that is not an account's
        lines = _audit_lines(server)
        refused = [ln for ln in lines if ln[2] == "sign_in" and "result=refused" in ln]
        assert len(refused) == 3 + 12
        assert sum(ln[1] == "unknown" for ln in refused) == 12
        assert not any(f"user{i}" in " ".join(ln) for ln in lines for i in range(12))
        assert sum(ln[2] == "sign_in" and "result=ok" in ln for ln in lines) == 2
    finally:
        server.stop()


def test_a_stranger_is_refused_before_the_body_is_read_and_json_bodies_are_capped(
        srv: ServerProcess) -> None:
    # "200 MB" announced, 64 KiB sent: the answer must come without the rest
    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as sock:
        sock.sendall(b"POST /api/subjects HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                     b"Content-Type: application/json\r\n"
                     + f"Content-Length: {200 << 20}\r\n\r\n".encode() + b" " * 65536)
        answer = ""
        while '"detail"' not in answer:  # head and body may come in separate packets
            chunk = sock.recv(65536).decode(errors="replace")
            assert chunk, f"closed without an answer: {answer!r}"
            answer += chunk
    assert answer.startswith("HTTP/1.1 401"), answer[:200]
    assert '"code":"unauthenticated"' in answer.replace(" ", "")
    with srv.client() as c:
        big = c.post("/api/subjects", content=b'{"code": "' + b"x" * (2 << 20) + b'"}',
                     headers={"content-type": "application/json"})
        assert big.status_code == 413
        assert big.json()["error"] == {"code": "body_too_large", "detail": None,
                                       "message": "a request body other than an upload is "
                                                  "at most 1024 KiB"}

        def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it arrives
            yield b'{"code": "'
            for _ in range(3):
                yield b"y" * (1 << 20)
            yield b'"}'

        chunked = c.post("/api/subjects", content=chunks(),
                         headers={"content-type": "application/json"})
        assert chunked.status_code == 413
        assert c.post("/api/subjects", json={"code": "SMALL-1"}).status_code == 201
