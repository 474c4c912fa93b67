"""A real server for tests: ``gaitdash serve`` in a subprocess on 127.0.0.1, a real client.

Signed in the way a fresh install is: the first start prints the administrator's random
password, which ``start`` reads from the server's console log and exchanges for a bearer
token (``client()`` and ``headers`` carry it). A data directory whose first start this object
did not see gets a fresh administrator from ``gaitdash user add --password-stdin``.
"""

from __future__ import annotations

import io
import os
import re
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

GAITDASH = Path(sys.executable).parent / "gaitdash"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """Start, stop, kill and restart one server on one data directory and database."""

    def __init__(self, data_dir: Path, database_url: str | None = None, *,
                 demo: bool = False, env: dict[str, str] | None = None,
                 args: list[str] | None = None) -> None:
        self.data_dir = data_dir
        self.database_url = database_url
        self.demo = demo
        self.env = env or {}
        self.args = args or []
        self.port = free_port()
        self.proc: subprocess.Popen[bytes] | None = None
        self.log = data_dir / "server.log"
        self.username: str | None = None
        self.password: str | None = None
        self.token: str | None = None

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 180.0) -> ServerProcess:  # a loaded 2-core machine
        self.data_dir.mkdir(parents=True, exist_ok=True)
        cmd = [str(GAITDASH), "serve", "--port", str(self.port), "--data-dir",
               str(self.data_dir), "--log-level", "warning"]
        if self.database_url:
            cmd += ["--database-url", self.database_url]
        if not self.demo:
            cmd.append("--no-demo")
        cmd += self.args
        env = {**os.environ, **self.env}
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log.read_text()[-3000:]}")
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1.0).status_code == 200:
                    self._sign_in()
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop()
        raise TimeoutError(f"server did not start: {self.log.read_text()[-3000:]}")

    def stop(self, timeout_s: float = 15.0) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        self.proc = None

    def kill(self) -> None:
        """SIGKILL: no shutdown hooks run, as in a power cut of the process."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(timeout=15)
        self.proc = None

    # -- credentials ------------------------------------------------------------------------

    def _first_start_password(self) -> tuple[str, str] | None:
        found = re.findall(r"user name: (\S+)\n\s+password:\s+(\S+)",
                           self.log.read_text(errors="replace"))
        return found[-1] if found else None

    def _cli(self, *args: str, stdin: str = "") -> str:
        cmd = [str(GAITDASH), *args, "--data-dir", str(self.data_dir)]
        if self.database_url:
            cmd += ["--database-url", self.database_url]
        done = subprocess.run(cmd, input=stdin, capture_output=True, text=True, timeout=60,
                              env={**os.environ, **self.env}, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(args)}: {done.stderr}")
        return done.stdout

    def _sign_in(self) -> None:
        if self.token is not None:
            return
        if self.password is None:
            first = self._first_start_password()
            if first is None:
                name, pw = f"admin-{secrets.token_hex(3)}", secrets.token_urlsafe(18)
                self._cli("user", "add", name, "--role", "admin", "--password-stdin",
                          stdin=pw + "\n")
                first = (name, pw)
            self.username, self.password = first
        assert self.username is not None
        self.token = self.token_for(self.username, self.password)

    def token_for(self, username: str, password: str) -> str:
        """A bearer token of ``username`` (signing in as an API client)."""
        r = httpx.post(f"{self.url}/api/auth/tokens", timeout=30,
                       json={"username": username, "password": password, "label": "tests"})
        r.raise_for_status()
        return str(r.json()["token"])

    def add_user(self, username: str, role: str = "clinician") -> tuple[str, str]:
        """A new account (through the administrator API): (password, bearer token)."""
        with self.client() as c:
            r = c.post("/api/users", json={"username": username, "role": role})
            r.raise_for_status()
            password = str(r.json()["password"])
        return password, self.token_for(username, password)

    @property
    def headers(self) -> dict[str, str]:
        """The administrator's credential, for WebSocket handshakes and raw requests."""
        assert self.token is not None, "not started"
        return {"Authorization": f"Bearer {self.token}"}

    def client(self, token: str | None = None) -> httpx.Client:
        """A client signed in as the administrator (or with ``token``; ``""``: anonymous)."""
        token = self.token if token is None else token
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, timeout=60.0, headers=headers)

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def synthetic_capture(seed: int, mag_disturbance: Any = None) -> bytes:
    """A raw capture of the synthetic clean walk ``seed`` (with a ``fusion.synthetic.
    MagDisturbance`` if given), as the suit's firmware sends it (AT mode): an upload that
    analyses like a real one."""
    from fusion import synthetic
    from hardware.device import default_config, device_stream
    from hardware.protocol import encode_frame

    rec = synthetic.walk(seed=seed, profile="clean", mag_disturbance=mag_disturbance).recording
    return b"".join(encode_frame(f) for f in device_stream(rec, default_config("at"),
                                                             loop=False))


def upload_walk(client: httpx.Client, seed: int = 0) -> str:
    """One synthetic walk uploaded as a raw capture (no subject): its session id, analysed."""
    up = client.post("/api/sessions", files=[("file", ("w.cap",
                                                        io.BytesIO(synthetic_capture(seed))))])
    assert up.status_code == 202, up.text
    sid = str(up.json()["id"])
    assert wait_ready(client, sid)["state"] == "ready"
    return sid


def add_walk_sessions(client: httpx.Client, subjects: dict[str, tuple[int, float | None]]
                      ) -> dict[str, str]:
    """One analysed synthetic walk per subject code (``code: (seed, height_m)``), uploaded
    as raw captures: the session ids by code, once all are ready."""
    ids = {}
    for code, (seed, height) in subjects.items():
        made = client.post("/api/subjects", json={"code": code, "height_m": height})
        assert made.status_code == 201, made.text
        r = client.post("/api/sessions", data={"subject_code": code}, files=[(
            "file", (f"{code}.cap", io.BytesIO(synthetic_capture(seed))))])
        assert r.status_code == 202, r.text
        ids[code] = str(r.json()["id"])
    for sid in ids.values():
        assert wait_ready(client, sid)["state"] == "ready"
    return ids


def wait_ready(client: httpx.Client, session_id: str, timeout_s: float = 300.0
               ) -> dict[str, Any]:
    """Poll a session until its analysis is done (or failed); returns the last detail."""
    deadline = time.monotonic() + timeout_s
    seen: list[float] = []
    while time.monotonic() < deadline:
        detail = client.get(f"/api/sessions/{session_id}").json()
        if detail.get("job"):
            seen.append(detail["job"]["progress"])
        if detail["state"] in ("ready", "failed"):
            detail["progress_seen"] = seen
            return detail
        time.sleep(0.05)
    raise TimeoutError(f"session {session_id} not ready: {detail}")


def live_check_until(data_dir: Path, emulator: Any, until: Any, timeout_s: float
                     ) -> dict[str, Any]:
    """Start a server whose live source is ``emulator`` (an ``hardware.emulator.Emulator``,
    not started yet), start a capture and poll ``/api/live/check`` every 0.5 s until
    ``until(check)`` holds: that check. The emulator and the server are stopped afterwards;
    AssertionError (with the last check) if it never holds within ``timeout_s``."""
    emulator.start()
    try:
        with ServerProcess(data_dir, args=["--serial-port", emulator.path]) as srv, \
                srv.client() as c:
            assert c.post("/api/live/start", json={}).status_code == 201
            deadline = time.monotonic() + timeout_s
            check: dict[str, Any] = {}
            try:
                while time.monotonic() < deadline:
                    time.sleep(0.5)
                    r = c.get("/api/live/check")
                    if r.status_code != 200:
                        continue
                    check = r.json()
                    if until(check):
                        return check
                raise AssertionError(f"the live check never showed it: {check}; emulator "
                                     f"{emulator.counters()}, error {emulator.error!r}")
            finally:
                c.post("/api/live/stop")
    finally:
        emulator.stop()
