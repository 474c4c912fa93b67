"""The real server under load: upload-to-analysed time and time-series latency.

Usage (from the repository root)::

    python -m bench.server             # ten-minute recording, 10 clients × 30 requests
    python -m bench.server --quick     # one-minute recording, 10 clients × 5 requests
    python -m bench.server --database-url postgresql+psycopg://…   # PostgreSQL instead

A ``gaitdash serve`` subprocess (``tests/_server.py``) on 127.0.0.1 with a temporary data
directory. Rows:

* upload → analysed: a seven-module recording in the binary capture format (the device's LIVE
  frames, AT mode, 40 frames/s, a configuration frame every second) and the same recording as
  gaitdash CSV, each from the start of the POST until ``/api/sessions/{id}`` says ``ready``
  (polled every 20 ms); the median of ``--repeat`` uploads after a first, cold one (which
  also starts the import processes) shown on its own.
* time-series latency: one client on an idle server (the cost of a request), then
  ``--clients`` threads, each with its own connection, request
  ``/series?kind=joints&max_points=2000`` of the analysed capture ``--requests`` times while
  uploads of the capture keep an import or an analysis running in the server.

Live frame-in → WebSocket-out latency is measured by ``bench/live_ws.py``.
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import httpx

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT / "tests") not in sys.path:  # the real-server harness lives with the tests
    sys.path.insert(0, str(REPO_ROOT / "tests"))

from _server import ServerProcess  # noqa: E402

from bench._common import first_data_frames, percentile  # noqa: E402

FRAME_RATE_HZ = 40.0  # AT mode: 200 Hz / 5
POLL_S = 0.02
TARGET_CAPTURE_S = 2.0
TARGET_SERIES_MEDIAN_MS = 100.0  # a plot that answers "at once"
TARGET_SERIES_P99_MS = 500.0
SERIES_PATH = "/api/sessions/{id}/series?kind=joints&max_points=2000"


@dataclass(frozen=True)
class Row:
    """One line of the table: a measured value beside its target (None: informational)."""

    label: str
    value: float
    unit: str
    target: float | None = None

    @property
    def ok(self) -> bool | None:
        return None if self.target is None else self.value < self.target

    def render(self) -> str:
        number = f"{self.value:.2f}" if self.unit == "s" else f"{self.value:.1f}"
        value = f"{number:>7} {self.unit:<2}"
        if self.target is None:
            return f"{self.label:<50} {value}".rstrip()
        target = f"< {self.target:g} {self.unit}"
        return f"{self.label:<50} {value}   {target:<9} {'✓' if self.ok else '✗'}"


@dataclass(frozen=True)
class Inputs:
    capture: bytes
    csv: bytes
    data_frames: int
    config_frames: int
    minutes: float


def make_inputs(minutes: float, seed: int = 0) -> Inputs:
    """A ``minutes``-long seven-module recording as capture bytes and as CSV.

    The synthetic walk (≈ 12 s) is looped by the device model: the sequence number and the
    device clock continue across loops, as a long recording's would.
    """
    from app.importers.csv_format import recording_to_csv
    from fusion import synthetic
    from hardware.decoded import frames_to_recording
    from hardware.device import default_config, device_stream
    from hardware.frames import DataFrame, Frame
    from hardware.protocol import encode_frame

    rec = synthetic.walk(seed=seed, profile="clean").recording
    n_data = round(minutes * 60 * FRAME_RATE_HZ)
    frames: list[Frame] = list(first_data_frames(device_stream(rec, default_config("at"),
                                                               loop=True), n_data))
    data = sum(isinstance(f, DataFrame) for f in frames)
    capture = b"".join(encode_frame(f) for f in frames)
    csv = recording_to_csv(frames_to_recording(frames)).encode()
    return Inputs(capture, csv, data, len(frames) - data, minutes)


def upload(client: httpx.Client, name: str, data: bytes) -> str:
    r = client.post("/api/sessions", files=[("file", (name, io.BytesIO(data)))])
    if r.status_code != 202:
        raise RuntimeError(f"upload of {name} refused: {r.status_code} {r.text[:300]}")
    return str(r.json()["id"])


def wait_state(client: httpx.Client, session_id: str, timeout_s: float = 120.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        detail = client.get(f"/api/sessions/{session_id}").json()
        if detail["state"] in ("ready", "failed"):
            if detail["state"] == "failed":
                raise RuntimeError(f"analysis of {session_id} failed: {detail.get('error')}")
            return str(detail["state"])
        time.sleep(POLL_S)
    raise TimeoutError(f"session {session_id} not analysed within {timeout_s:g} s")


def upload_to_analysed(client: httpx.Client, name: str, data: bytes) -> tuple[float, float, str]:
    """(seconds until the POST returned, seconds until ``ready``, session id)."""
    t0 = time.perf_counter()
    sid = upload(client, name, data)
    t_post = time.perf_counter() - t0
    wait_state(client, sid)
    return t_post, time.perf_counter() - t0, sid


@dataclass
class _Load:
    """Uploads the capture again and again until stopped: an import or analysis is always
    running (one analysis worker) while the clients measure."""

    url: str
    data: bytes
    headers: dict[str, str]  # the credential (a bearer token)
    stop: threading.Event = field(default_factory=threading.Event)
    windows: list[tuple[float, float]] = field(default_factory=list)
    current: float | None = None
    error: BaseException | None = None

    def run(self) -> None:
        try:
            with httpx.Client(base_url=self.url, timeout=60.0, headers=self.headers) as c:
                while not self.stop.is_set():
                    self.current = time.perf_counter()
                    sid = upload(c, "load.cap", self.data)
                    wait_state(c, sid)
                    self.windows.append((self.current, time.perf_counter()))
                    self.current = None
        except BaseException as e:  # reported by the caller, never lost in the thread
            self.error = e

    def covered(self, t0: float, t1: float, now: float) -> bool:
        """Whether [t0, t1] lies inside one upload-to-analysed window."""
        spans = self.windows + ([(self.current, now)] if self.current is not None else [])
        return any(a <= t0 and t1 <= b for a, b in spans)


def serial_latency(url: str, headers: dict[str, str], session_id: str, n: int) -> list[float]:
    """Latencies (ms) of ``n`` series requests one after another on an idle server: the cost
    of one request, without queueing (``headers``: the credential, as every client sends)."""
    path = SERIES_PATH.format(id=session_id)
    out = []
    with httpx.Client(base_url=url, timeout=30.0, headers=headers) as c:
        c.get(path).raise_for_status()  # warm-up: imports, page cache
        for _ in range(n):
            t0 = time.perf_counter()
            c.get(path).raise_for_status()
            out.append((time.perf_counter() - t0) * 1000)
    return out


def series_latency(url: str, headers: dict[str, str], session_id: str, load_data: bytes, *,
                   clients: int, requests: int, budget_s: float = 60.0
                   ) -> tuple[list[float], int, int]:
    """Latencies (ms) of ``clients × requests`` series requests under an upload load; also how
    many ran entirely while an upload or analysis was in progress, and how many analyses the
    load finished meanwhile."""
    path = SERIES_PATH.format(id=session_id)
    load = _Load(url, load_data, headers)
    loader = threading.Thread(target=load.run, name="bench-load", daemon=True)
    spans: list[tuple[float, float]] = []
    errors: list[str] = []
    lock = threading.Lock()
    barrier = threading.Barrier(clients + 1)
    deadline = time.monotonic() + budget_s

    def client() -> None:
        with httpx.Client(base_url=url, timeout=30.0, headers=headers) as c:
            barrier.wait(timeout=60)
            for _ in range(requests):
                if time.monotonic() > deadline:
                    break
                t0 = time.perf_counter()
                r = c.get(path)
                t1 = time.perf_counter()
                with lock:
                    (spans.append((t0, t1)) if r.status_code == 200
                     else errors.append(f"{r.status_code} {r.text[:200]}"))

    threads = [threading.Thread(target=client, name=f"bench-client-{i}") for i in range(clients)]
    for t in threads:
        t.start()
    loader.start()
    time.sleep(0.3)  # let the first upload reach the server before the clients start
    barrier.wait(timeout=60)
    for t in threads:
        t.join(timeout=budget_s + 30)
    now = time.perf_counter()
    load.stop.set()
    loader.join(timeout=120)
    if load.error is not None:
        raise RuntimeError(f"the load thread failed: {load.error}")
    if errors:
        raise RuntimeError(f"{len(errors)} series requests failed, first: {errors[0]}")
    covered = sum(load.covered(a, b, now) for a, b in spans)
    return [(b - a) * 1000 for a, b in spans], covered, len(load.windows)


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.server", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="one-minute recording, 5 requests per client, one measured upload each")
    p.add_argument("--minutes", type=float, default=None, help="recording length (default 10)")
    p.add_argument("--clients", type=int, default=10)
    p.add_argument("--requests", type=int, default=None, help="per client (default 30)")
    p.add_argument("--repeat", type=int, default=None, help="uploads per format (default 3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--database-url", default=None, help="default SQLite in the temp data dir")
    p.add_argument("--no-live", action="store_true",
                   help="skip the live frame-in → WebSocket-out latency (bench.live_ws)")
    args = p.parse_args(argv)
    minutes = args.minutes or (1.0 if args.quick else 10.0)
    n_requests = args.requests or (5 if args.quick else 30)
    repeat = args.repeat or (1 if args.quick else 3)

    t_start = time.perf_counter()
    inputs = make_inputs(minutes, args.seed)
    t_made = time.perf_counter() - t_start
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="gaitdash-bench-") as tmp:
        # the load generator uploads back to back on purpose: no per-principal upload limit
        srv = ServerProcess(Path(tmp) / "data", args.database_url,
                            env={"GAITDASH_UPLOAD_RATE": "1000000/1",
                                 "GAITDASH_UPLOAD_CONCURRENT": "64"})
        with srv, srv.client() as c:
            backend = c.get("/api/health").json()["database"]
            print(f"gaitdash server bench — {backend}, {os.cpu_count()} CPUs, 1 analysis worker; "
                  f"a {minutes:g}-minute seven-module recording, AT mode "
                  f"{FRAME_RATE_HZ:g} frames/s ({inputs.data_frames} data + "
                  f"{inputs.config_frames} configuration frames; made in {t_made:.1f} s)")
            print(f"files: capture {_mb(len(inputs.capture))}, CSV {_mb(len(inputs.csv))}; "
                  f"median of {repeat} upload(s) each after a cold one, polled every "
                  f"{POLL_S * 1000:g} ms\n")
            # The first upload after start also starts the import pool's processes.
            _, cold, ready_sid = upload_to_analysed(c, "walk.cap", inputs.capture)
            rows.append(Row("first upload after start, binary capture (cold)", cold, "s"))
            for fmt, name, data, target in (
                    ("binary capture", "walk.cap", inputs.capture, TARGET_CAPTURE_S),
                    ("CSV", "walk.csv", inputs.csv, None)):
                runs = [upload_to_analysed(c, name, data) for _ in range(repeat)]
                rows.append(Row(f"upload → analysed, {fmt} ({_mb(len(data))})",
                                statistics.median(r[1] for r in runs), "s", target))
                rows.append(Row("  of which the POST (upload, import, store)",
                                statistics.median(r[0] for r in runs), "s"))
            idle = serial_latency(srv.url, srv.headers, ready_sid, 10 if args.quick else 20)
            rows.append(Row("series joints/2000, 1 client, idle: median",
                            statistics.median(idle), "ms"))
            lat, covered, finished = series_latency(srv.url, srv.headers, ready_sid,
                                                    inputs.capture, clients=args.clients,
                                                    requests=n_requests)
            label = f"series joints/2000, {args.clients} clients + uploads"
            rows.append(Row(f"{label}: median", statistics.median(lat), "ms",
                            TARGET_SERIES_MEDIAN_MS))
            rows.append(Row(f"{label}: p99", percentile(lat, 99), "ms", TARGET_SERIES_P99_MS))
    print(f"{'measure':<50} {'value':>10}   {'target'}")
    print("-" * 76)
    for row in rows:
        print(row.render())
    print(f"\nseries: {len(lat)} requests ({args.clients} × {n_requests}), {covered} of them "
          f"entirely during an upload or analysis ({finished} analyses finished meanwhile)")
    missed = [r.label.strip() for r in rows if r.ok is False]
    print(f"targets: {'all met' if not missed else 'missed: ' + '; '.join(missed)} "
          f"(bench ran {time.perf_counter() - t_start:.0f} s)")
    if not (args.quick or args.no_live):
        from bench.live_ws import main as live_main

        print()
        live_main(["--seconds", "8", "--upload-minutes", str(minutes)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
