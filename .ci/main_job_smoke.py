"""CI: README command 1 really starts the dashboard — `gaitdash` (no arguments) serves the page,
the demo session gets analysed and the emulated suit is there as the live source — then stops."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx


def main() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as data:
        env = {**os.environ, "GAITDASH_DATA_DIR": data, "GAITDASH_PORT": str(port)}
        gaitdash = Path(sys.executable).parent / "gaitdash"
        proc = subprocess.Popen([str(gaitdash)], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        try:
            base = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + 120
            while True:
                if proc.poll() is not None or time.monotonic() > deadline:
                    print(proc.stdout.read() if proc.stdout else "", file=sys.stderr)
                    print("the dashboard did not come up", file=sys.stderr)
                    return 1
                try:
                    sessions = httpx.get(f"{base}/api/sessions", timeout=2).json()
                    if sessions and sessions[0]["state"] == "ready":
                        break
                except (httpx.HTTPError, ValueError, KeyError, IndexError):
                    pass
                time.sleep(0.5)
            page = httpx.get(f"{base}/", timeout=5)
            assert page.status_code == 200 and "gaitdash" in page.text, page.status_code
            assert httpx.get(f"{base}/vendor/plotly.min.js", timeout=5).status_code == 200
            live = httpx.post(f"{base}/api/live/start", json={}, timeout=10)
            assert live.status_code == 201, live.text
            print(f"dashboard up on {base}: demo session {sessions[0]['id']} ready, page "
                  f"{len(page.text)} bytes, live capture from {live.json()['port']}")
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
