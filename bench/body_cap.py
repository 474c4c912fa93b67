"""What an oversized request body costs the real server: resident memory before, at its peak
and after, per route and way of sending.

Usage (from the repository root)::

    python -m bench.body_cap              # 600 MiB bodies
    python -m bench.body_cap --mib 100    # smaller

A ``gaitdash serve`` subprocess (``tests/_server.py``) on 127.0.0.1. Each row sends one body,
without signing in, as an attacker would: ``multipart/form-data`` (the Content-Type that once
skipped the body cap) or JSON, announced by ``Content-Length`` or chunked (no length). The
server's peak resident memory is reset before each row (``/proc/<pid>/clear_refs``: 5) and read
after it (``VmHWM``), so the peak counts whatever the request made the server hold, however
briefly. Target: every row's peak within 50 MiB of the resident memory before it.
``tests/test_body_cap.py`` uses :func:`measure` the same way.
"""

from __future__ import annotations

import argparse
import socket
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT / "tests") not in sys.path:  # the real-server harness lives with the tests
    sys.path.insert(0, str(REPO_ROOT / "tests"))

from _server import ServerProcess  # noqa: E402

from bench._common import proc_memory_kib  # noqa: E402

MIB = 1 << 20
TARGET_MIB = 50.0
BOUNDARY = "gaitdashbenchboundary"
#: (route, Content-Type kind, chunked) — the sign-in doors answer strangers, so they are the
#: ones an attacker without an account reaches with a body
ROWS = (("/api/auth/login", "multipart", False), ("/api/auth/login", "multipart", True),
        ("/api/auth/review", "multipart", False), ("/api/auth/tokens", "json", True))


def rss_mib(pid: int) -> float:
    """The process's resident memory now (MiB)."""
    return proc_memory_kib(pid)["VmRSS"] / 1024


def reset_peak(pid: int) -> None:
    """Start counting the peak resident memory afresh (Linux ≥ 4.0, our own child)."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")


def peak_mib(pid: int) -> float:
    """The peak resident memory since :func:`reset_peak` (MiB)."""
    return proc_memory_kib(pid)["VmHWM"] / 1024


@dataclass(frozen=True)
class Sent:
    """One oversized request: the status the server answered (0: none before it closed),
    bytes of the body it took before answering or closing, and the memory it used."""

    path: str
    kind: str
    chunked: bool
    size_mib: float
    status: int
    sent_mib: float
    seconds: float
    before_mib: float
    peak_mib: float
    after_mib: float

    @property
    def grew_mib(self) -> float:
        return max(self.peak_mib, self.after_mib) - self.before_mib


def _head(port: int, path: str, kind: str, chunked: bool, size: int) -> bytes:
    ctype = f"multipart/form-data; boundary={BOUNDARY}" if kind == "multipart" \
        else "application/json"
    length = "Transfer-Encoding: chunked" if chunked else f"Content-Length: {size}"
    return (f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: {ctype}\r\n"
            f"{length}\r\nConnection: close\r\n\r\n").encode()


def _body_chunks(kind: str, size: int) -> list[bytes]:
    """The body as 1 MiB pieces: one file part of ``size`` bytes (multipart), or one long
    JSON string."""
    if kind == "multipart":
        start = (f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"file\"; "
                 f"filename=\"big.bin\"\r\nContent-Type: application/octet-stream\r\n\r\n"
                 ).encode()
        end = f"\r\n--{BOUNDARY}--\r\n".encode()
    else:
        start, end = b'{"username": "a", "password": "', b'"}'
    filler = size - len(start) - len(end)
    return [start, *([b"x" * MIB] * (filler // MIB)), b"x" * (filler % MIB), end]


def send(port: int, path: str, kind: str, chunked: bool, size: int, timeout_s: float = 120.0
         ) -> tuple[int, int, float]:
    """Send one oversized POST on a raw socket, reading the answer meanwhile: (status or 0,
    body bytes sent, seconds). A server that answers early and closes stops the sending."""
    answer = bytearray()
    t0 = time.monotonic()
    sent = 0
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:

        def read() -> None:
            try:
                while chunk := sock.recv(65536):
                    answer.extend(chunk)
            except OSError:
                pass

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        try:
            sock.sendall(_head(port, path, kind, chunked, size))
            for piece in _body_chunks(kind, size):
                if not piece:
                    continue
                sock.sendall(f"{len(piece):x}\r\n".encode() + piece + b"\r\n" if chunked
                             else piece)
                sent += len(piece)
                if answer.startswith(b"HTTP/") and b"\r\n\r\n" in answer:
                    break  # answered before the body was read: the rest is not needed
            else:
                if chunked:
                    sock.sendall(b"0\r\n\r\n")
        except OSError:  # closed by the server (reset, broken pipe)
            pass
        reader.join(timeout_s)
    status = int(answer[9:12]) if answer.startswith(b"HTTP/1.1 ") else 0
    return status, sent, time.monotonic() - t0


def measure(srv: ServerProcess, path: str, kind: str, chunked: bool, size: int) -> Sent:
    """One row: the request sent to ``srv`` and its memory read from ``/proc``."""
    assert srv.proc is not None
    pid = srv.proc.pid
    before = rss_mib(pid)
    reset_peak(pid)
    status, sent, seconds = send(srv.port, path, kind, chunked, size)
    peak = peak_mib(pid)
    deadline = time.monotonic() + 10  # let the server finish with the request
    while time.monotonic() < deadline and srv.client("").get("/api/health").status_code != 200:
        time.sleep(0.1)
    after = rss_mib(pid)
    return Sent(path, kind, chunked, size / MIB, status, sent / MIB, seconds, before,
                max(peak, after), after)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mib", type=float, default=600.0, help="body size (MiB), default 600")
    args = ap.parse_args(argv)
    size = int(args.mib * MIB)
    with tempfile.TemporaryDirectory(prefix="gaitdash-bodycap-") as tmp, \
            ServerProcess(Path(tmp) / "data") as srv:
        print(f"{'route':<18} {'body':<10} {'sent as':<15} {'status':>6} {'taken MiB':>10} "
              f"{'s':>6} {'RSS before':>11} {'peak':>7} {'after':>7} {'grew':>6}")
        worst = 0.0
        for path, kind, chunked in ROWS:
            row = measure(srv, path, kind, chunked, size)
            worst = max(worst, row.grew_mib)
            how = "chunked" if chunked else "Content-Length"
            print(f"{path:<18} {kind:<10} {how:<15} {row.status:>6} {row.sent_mib:>10.1f} "
                  f"{row.seconds:>6.2f} {row.before_mib:>11.0f} {row.peak_mib:>7.0f} "
                  f"{row.after_mib:>7.0f} {row.grew_mib:>+6.0f}")
        ok = worst <= TARGET_MIB
        print(f"\n{args.mib:g} MiB bodies without signing in: the server's memory grew by at "
              f"most {worst:.0f} MiB (target ≤ {TARGET_MIB:g}) {'✓' if ok else '✗'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
