"""Serving the plots' time series under load: bounded memory, bounded work, a free server.

Why: 200 concurrent series requests once held all 40 of the server's request threads with
numpy and JSON work — and the interpreter lock with them — so ``/api/health`` (and a revoke,
a sign-in) waited seconds behind them, and every new zoom window kept its payload (≈ 120 MB at
200 000 points) in a cache bounded by its number of entries. Here:

* the work runs in worker processes of its own (``series_workers``): the server's event loop
  and request threads never wait for a decimation nor for its interpreter lock; at most
  ``series_queue`` windows wait for them, more are answered 503 with ``Retry-After``;
* requests for the same window share one computation (the page's plots, a burst of
  identical links);
* what is kept is bounded by bytes (:class:`app.byte_cache.ByteLRU`): the finished JSON in
  the server (``series_cache_mib``), the analyses' arrays — read member by member from their
  ``.npz`` (:func:`app.analysis_store.open_npz`) — in each worker and in the server for the
  3D view and the exports (``analysis_cache_mib`` each).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np

from app.analysis_store import StoredAnalysis, open_npz
from app.byte_cache import ByteLRU
from app.processes import die_with_parent

__all__ = ["SeriesBusyError", "SeriesService"]

_MIB = 1024 * 1024

Window = tuple[float, float] | None


class _Analyses:
    """Stored analyses by checksum, their arrays read when first asked for, within a byte
    budget (one per process)."""

    def __init__(self, budget_bytes: int) -> None:
        self.arrays: ByteLRU[np.ndarray] = ByteLRU(budget_bytes)
        # the opened files: a time base and the member names each (their arrays are above)
        self._opened: ByteLRU[StoredAnalysis] = ByteLRU(max(budget_bytes // 8, _MIB))

    def get(self, path: str, sha256: str) -> StoredAnalysis:
        found = self._opened.get(sha256)
        if found is None:
            found = open_npz(Path(path), self.arrays, sha256)
            self._opened.put(sha256, found, found.time_s.nbytes + 4096)
        return found


_worker: _Analyses | None = None  # in a series worker process


def _init_worker(budget_bytes: int, parent_pid: int) -> None:
    global _worker
    die_with_parent(parent_pid)
    _worker = _Analyses(budget_bytes)


def _ready() -> bool:
    return _worker is not None


def _series_json(path: str, sha256: str, kind: str, max_points: int, t_range: Window
                 ) -> bytes:
    """In a worker: the JSON of one window's series."""
    from app.series import stored_series_payload

    assert _worker is not None, "not a series worker"
    payload = stored_series_payload(_worker.get(path, sha256), kind, max_points=max_points,
                                    t_range=t_range)
    return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()


class SeriesBusyError(RuntimeError):
    """More series windows are waiting than the server queues: try again shortly."""


class SeriesService:
    """The stored analyses' arrays and series payloads of one server process."""

    def __init__(self, *, workers: int = 1, queue: int = 64,
                 series_cache_bytes: int = 64 * _MIB,
                 analysis_cache_bytes: int = 256 * _MIB) -> None:
        self._workers, self._budget = workers, analysis_cache_bytes
        self._pool = self._new_pool()
        self._queue = queue
        self._pending = 0  # computations submitted and not done (event loop thread only)
        self._inflight: dict[tuple[Any, ...], asyncio.Future[bytes]] = {}
        self.computed = 0  # computations started (a window asked again is not one)
        self.payloads: ByteLRU[bytes] = ByteLRU(series_cache_bytes)
        self._analyses = _Analyses(analysis_cache_bytes)

    def _new_pool(self) -> ProcessPoolExecutor:
        pool = ProcessPoolExecutor(max_workers=self._workers,
                                   mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker,
                                   initargs=(self._budget, os.getpid()))
        for _ in range(self._workers):  # started now, not by the first plot
            pool.submit(_ready)
        return pool

    @classmethod
    def from_settings(cls, settings: Any) -> SeriesService:
        return cls(workers=settings.series_workers, queue=settings.series_queue,
                   series_cache_bytes=settings.series_cache_mib * _MIB,
                   analysis_cache_bytes=settings.analysis_cache_mib * _MIB)

    @property
    def arrays(self) -> ByteLRU[np.ndarray]:
        """The server process's own array cache (the 3D view, exports, the agreement)."""
        return self._analyses.arrays

    def stored(self, path: str, sha256: str) -> StoredAnalysis:
        """The analysis stored at ``path`` (immutable: keyed by its checksum), its arrays
        read when first asked for. Thread-safe, blocking: call it off the event loop."""
        return self._analyses.get(path, sha256)

    async def series_json(self, path: str, sha256: str, kind: str, max_points: int,
                          t_range: Window = None) -> bytes:
        """The JSON of :func:`app.series.stored_series_payload` for one window: from the
        cache, from a computation already running for it, or from a new one in a worker
        (:class:`SeriesBusyError` when ``queue`` computations are waiting already, or the
        worker died: it is replaced)."""
        key = (sha256, kind, max_points, t_range)
        cached = self.payloads.get(key)
        if cached is not None:
            return cached
        running = self._inflight.get(key)
        if running is None:
            if self._pending >= self._queue:
                raise SeriesBusyError(f"{self._pending} series are being prepared")
            self._pending += 1
            self.computed += 1
            pool = self._pool
            running = asyncio.get_running_loop().run_in_executor(
                pool, _series_json, path, sha256, kind, max_points, t_range)
            self._inflight[key] = running
            running.add_done_callback(lambda f: self._finished(key, f, pool))
        try:
            # shielded: a client that goes away does not cancel the others' computation
            return await asyncio.shield(running)
        except BrokenProcessPool as e:
            raise SeriesBusyError("the series worker stopped; it is being restarted") from e

    def _finished(self, key: tuple[Any, ...], fut: asyncio.Future[bytes],
                  pool: ProcessPoolExecutor) -> None:
        self._pending -= 1
        self._inflight.pop(key, None)
        if fut.cancelled():
            return
        err = fut.exception()
        if err is None:
            data = fut.result()
            self.payloads.put(key, data, len(data))
        elif isinstance(err, BrokenProcessPool) and pool is self._pool:
            self._pool = self._new_pool()
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        """Stop the workers now (a computation in progress is abandoned)."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
            with contextlib.suppress(Exception):
                proc.terminate()
                proc.join(timeout=5)
