"""The series path under load: ``/api/health`` latency and the server's resident memory while
200 concurrent series requests are served, on a long session.

Usage (from the repository root)::

    python -m bench.series_load                 # 40-minute session at 200 Hz
    python -m bench.series_load --minutes 5     # quicker
    python -m bench.series_load --data-dir /tmp/sl --prepare-only   # analyse once, then:
    python -m bench.series_load --data-dir /tmp/sl                  # this checkout
    python -m bench.series_load --data-dir /tmp/sl --server-pythonpath /other/checkout

A ``gaitdash serve`` subprocess (``tests/_server.py``) on 127.0.0.1 with a temporary data
directory; the session is the synthetic walk (≈ 12 s) looped by the device model to
``--minutes`` of the device's full-rate RAW stream (200 Hz, seven modules), uploaded as a raw
capture and analysed by the server. Then, each round with a prober asking ``/api/health``
every 20 ms and the server's VmRSS read every 0.1 s:

* ``page``: ``--clients`` concurrent requests of what the page asks first
  (``kind=joints&max_points=2000``, the whole recording), on a cold cache;
* ``zoom``: ``--clients`` concurrent requests of distinct zoom windows, each a new window of
  ``--window-s`` at ``max_points=20000`` (what a review link's holder can send).

Each round prints health p50/p99/max, the series answers (200 / 503) and their p50, and the
resident memory before, at its peak and after. Requests and rounds are bounded in count and
time; nothing but 127.0.0.1 is contacted.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import multiprocessing
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT / "tests") not in sys.path:  # the real-server harness lives with the tests
    sys.path.insert(0, str(REPO_ROOT / "tests"))

from _server import ServerProcess, wait_ready  # noqa: E402

from bench._common import first_data_frames, percentile, proc_memory_kib  # noqa: E402

TARGET_HEALTH_P99_MS = 100.0
PROBE_EVERY_S = 0.02


def make_capture(minutes: float, seed: int = 0) -> bytes:
    """``minutes`` of the device's full-rate RAW stream (200 Hz) of the looped synthetic walk,
    as the bytes of a raw capture (AT mode)."""
    from fusion import synthetic
    from hardware.device import default_config, device_stream
    from hardware.frames import FrameType
    from hardware.protocol import encode_frame

    rec = synthetic.walk(seed=seed, profile="clean").recording
    cfg = default_config("at", stream_type=FrameType.RAW)
    n_data = round(minutes * 60 * cfg.sample_rate_hz / cfg.stream_divider)
    out = io.BytesIO()
    for frame in first_data_frames(device_stream(rec, cfg, loop=True), n_data):
        out.write(encode_frame(frame))
    return out.getvalue()


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def rss_mib(pid: int) -> float:
    """Resident memory (MiB) of ``pid`` and its child processes (the import and series
    workers), from /proc."""
    todo, total = [pid], 0
    while todo:
        p = todo.pop()
        total += proc_memory_kib(p).get("VmRSS", 0)
        todo += _children(p)
    return total / 1024


def _watch(url: str, pid: int, stop: Any, ready: Any, out: Any) -> None:
    """In a process of its own: health latencies (ms) and the server's resident memory until
    ``stop`` is set — apart from the load's client, whose parsing of 200 answers would hold
    a thread's interpreter lock and be measured as the server's latency."""
    health_ms: list[float] = []
    rss: list[float] = []
    with httpx.Client(timeout=60) as c:
        next_rss = 0.0
        while not stop.is_set():
            t = time.perf_counter()
            r = c.get(f"{url}/api/health")
            if r.status_code == 200:
                health_ms.append((time.perf_counter() - t) * 1e3)
                ready.set()
            if time.monotonic() >= next_rss:
                rss.append(rss_mib(pid))
                next_rss = time.monotonic() + 0.1
            stop.wait(PROBE_EVERY_S)
    out.send((health_ms, rss))


class Watch:
    """The prober process of :func:`_watch`, started and stopped around a round."""

    def __init__(self, url: str, pid: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.stop, self._ready = ctx.Event(), ctx.Event()
        self._recv, send = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_watch, args=(url, pid, self.stop, self._ready, send),
                                 daemon=True)
        self.health_ms: list[float] = []
        self.rss: list[float] = []

    def start(self) -> None:
        """Started, and probing: returns once a first health answer arrived."""
        self._proc.start()
        if not self._ready.wait(120):
            raise RuntimeError("the prober got no health answer in 120 s")

    def join(self) -> None:
        self.health_ms, self.rss = self._recv.recv()
        self._proc.join()


@dataclass(frozen=True)
class Round:
    name: str
    health_p50_ms: float
    health_p99_ms: float
    health_max_ms: float
    ok: int
    busy: int
    other: int
    series_p50_s: float
    rss_before: float
    rss_peak: float
    rss_after: float


async def _burst(url: str, headers: dict[str, str], paths: list[str]
                 ) -> list[tuple[int, float]]:
    limits = httpx.Limits(max_connections=len(paths) + 8, max_keepalive_connections=0)
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=600,
                                 limits=limits) as c:
        async def one(path: str) -> tuple[int, float]:
            t = time.perf_counter()
            r = await c.get(path)
            await r.aread()
            return r.status_code, time.perf_counter() - t

        return list(await asyncio.gather(*(one(p) for p in paths)))


def run_round(srv: ServerProcess, name: str, paths: list[str]) -> Round:
    assert srv.proc is not None
    pid = srv.proc.pid
    before = rss_mib(pid)
    watch = Watch(srv.url, pid)
    watch.start()
    time.sleep(0.5)  # a few idle probes first
    got = asyncio.run(_burst(srv.url, srv.headers, paths))
    time.sleep(0.5)
    watch.stop.set()
    watch.join()
    codes = [c for c, _ in got]
    ok_times = [t for c, t in got if c == 200]
    return Round(name, percentile(watch.health_ms, 50), percentile(watch.health_ms, 99),
                 max(watch.health_ms), codes.count(200), codes.count(503),
                 len(codes) - codes.count(200) - codes.count(503),
                 statistics.median(ok_times) if ok_times else float("nan"),
                 before, max([before, *watch.rss]), rss_mib(pid))


def _session(c: httpx.Client, minutes: float) -> tuple[str, float]:
    """A ready session of ``minutes`` (one already there, or uploaded now): id, end time."""
    for row in c.get("/api/sessions").json():
        if row.get("source_filename") == f"long-{minutes:g}min.cap" and row["state"] == "ready":
            detail = c.get(f"/api/sessions/{row['id']}").json()
            print(f"session: {minutes:g} min at 200 Hz, analysed before", flush=True)
            return str(row["id"]), float(detail["timeline"]["t1"])
    t = time.perf_counter()
    capture = make_capture(minutes)
    print(f"session: {minutes:g} min at 200 Hz, capture {len(capture) / 2**20:.0f} MiB "
          f"(made in {time.perf_counter() - t:.0f} s)", flush=True)
    t = time.perf_counter()
    r = c.post("/api/sessions", timeout=600,
               files=[("file", (f"long-{minutes:g}min.cap", io.BytesIO(capture)))])
    r.raise_for_status()
    sid = str(r.json()["id"])
    detail = wait_ready(c, sid, timeout_s=3600)
    assert detail["state"] == "ready", detail
    print(f"uploaded and analysed in {time.perf_counter() - t:.0f} s", flush=True)
    return sid, float(detail["timeline"]["t1"])


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=40.0)
    ap.add_argument("--clients", type=int, default=200)
    ap.add_argument("--window-s", type=float, default=600.0)
    ap.add_argument("--server-pythonpath", default=None,
                    help="run the server from another checkout (PYTHONPATH of the server only)")
    ap.add_argument("--data-dir", type=Path, default=None,
                    help="keep the server's data here and reuse a session analysed there "
                         "before (the long analysis once, e.g. for a before/after pair)")
    ap.add_argument("--prepare-only", action="store_true",
                    help="upload and analyse the session, then stop (needs --data-dir)")
    args = ap.parse_args(argv)
    if not 1 <= args.clients <= 1000:
        ap.error("--clients must be 1 … 1000")
    if args.prepare_only and args.data_dir is None:
        ap.error("--prepare-only needs --data-dir")
    env = {"PYTHONPATH": args.server_pythonpath} if args.server_pythonpath else {}
    with tempfile.TemporaryDirectory(prefix="gaitdash-series-load-") as tmp:
        srv = ServerProcess(args.data_dir or Path(tmp) / "data", env=env)
        srv.start()
        try:
            with srv.client() as c:
                sid, t_end = _session(c, args.minutes)
            print(f"{os.cpu_count()} CPUs; server {args.server_pythonpath or 'this checkout'}",
                  flush=True)
            if args.prepare_only:
                return 0
            base = f"/api/sessions/{sid}/series"
            page = [f"{base}?kind=joints&max_points=2000"] * args.clients
            span = max(t_end - args.window_s, 1.0)
            zoom = [f"{base}?kind=joints&max_points=20000&t0={span * i / args.clients:.3f}"
                    f"&t1={span * i / args.clients + args.window_s:.3f}"
                    for i in range(args.clients)]
            rounds = [run_round(srv, "page (same request)", page),
                      run_round(srv, "zoom (distinct windows)", zoom)]
        finally:
            srv.stop()
    print(f"\n{args.clients} concurrent series requests, {args.minutes:g}-minute session; "
          f"health probed every {PROBE_EVERY_S * 1e3:.0f} ms")
    head = (f"{'round':<24} {'health p50':>10} {'p99':>8} {'max':>8}  {'200':>4} {'503':>4} "
            f"{'series p50':>10}  {'RSS before':>10} {'peak':>7} {'after':>7}")
    print(head)
    print("-" * len(head))
    for rd in rounds:
        print(f"{rd.name:<24} {rd.health_p50_ms:>7.1f} ms {rd.health_p99_ms:>5.0f} ms "
              f"{rd.health_max_ms:>5.0f} ms  {rd.ok:>4} {rd.busy:>4} {rd.series_p50_s:>8.2f} s  "
              f"{rd.rss_before:>6.0f} MiB {rd.rss_peak:>6.0f}  {rd.rss_after:>6.0f}"
              + (f"  ({rd.other} other)" if rd.other else ""))
    worst = max(rd.health_p99_ms for rd in rounds)
    print(f"\nhealth p99 {worst:.0f} ms: target < {TARGET_HEALTH_P99_MS:g} ms "
          f"{'✓' if worst < TARGET_HEALTH_P99_MS else '✗'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
