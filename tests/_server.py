"""A real server for tests: ``gaitdash serve`` in a subprocess on 127.0.0.1, a real client."""

from __future__ import annotations

import os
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

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 60.0) -> ServerProcess:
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

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=60.0)

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def wait_ready(client: httpx.Client, session_id: str, timeout_s: float = 120.0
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
