"""The series path under load: what it keeps is bounded by bytes, a decimation never copies
its window whole, a stored analysis is read member by member, identical windows are worked out
once, and beyond the queue a window is refused (503) instead of waiting unbounded — with the
real worker process and the real ``.npz`` files; through a real server the route answers the
same JSON as before."""

from __future__ import annotations

import asyncio
import io
import json
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.analysis_store import analysis_to_npz, load_npz, open_npz
from app.byte_cache import ByteLRU
from app.series import decimation_indices, stored_series_payload
from app.series_service import SeriesBusyError, SeriesService
from fusion import Analysis

MIB = 1024 * 1024


def test_byte_lru_evicts_the_least_recently_used_by_bytes() -> None:
    c: ByteLRU[str] = ByteLRU(100)
    c.put("a", "A", 40)
    c.put("b", "B", 40)
    assert c.get("a") == "A"  # a is now the most recent
    c.put("c", "C", 40)  # 120 > 100: b goes, not a
    assert c.get("b") is None and c.get("a") == "A" and c.get("c") == "C"
    c.put("huge", "H", 101)  # larger than the whole budget: not kept, nothing evicted for it
    assert c.get("huge") is None and c.stats().bytes == 80
    c.put("a", "A2", 10)  # replacing counts the new size only
    s = c.stats()
    assert (s.bytes, s.entries, s.evictions) == (50, 2, 1)
    with pytest.raises(ValueError):
        ByteLRU(-1)


def test_decimating_a_long_window_never_copies_it_whole() -> None:
    """Forty minutes at 200 Hz, three columns (11 MB as float64) to 2 000 points: beyond its
    input the decimation holds < 8 MB at its peak (it held 37 MB: a transposed copy and the
    whole window gathered into buckets, once per bisection step)."""
    rng = np.random.default_rng(3)
    y = np.cumsum(rng.normal(size=(480_000, 3)), axis=0)
    y[100_000:100_400, 1] = np.nan  # a gap, the NaN-aware path too
    tracemalloc.start()
    try:
        idx = decimation_indices(y, 2000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * MIB, f"{peak / MIB:.1f} MiB"
    assert idx.size <= 2000 and idx[0] == 0 and idx[-1] == len(y) - 1
    for c in (0, 2):  # each column's extremes are kept
        assert y[idx, c].min() == y[:, c].min() and y[idx, c].max() == y[:, c].max()
    # float32 input (what a file could hand over) is decimated where it is, the same way
    assert np.array_equal(decimation_indices(y.astype(np.float32), 2000),
                          decimation_indices(y.astype(np.float32).astype(np.float64), 2000))


@pytest.fixture(scope="module")
def stored_file(walk_analysis: Analysis, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("npz") / "analysis.npz"
    path.write_bytes(analysis_to_npz(walk_analysis))
    return path


def test_a_stored_analysis_is_read_member_by_member_within_its_budget(stored_file: Path
                                                                       ) -> None:
    eager = load_npz(stored_file.read_bytes())
    cache: ByteLRU[np.ndarray] = ByteLRU(64 * MIB)
    lazy = open_npz(stored_file, cache, "sha")
    assert cache.stats().entries == 0  # opening reads the time base, no group
    assert {g: sorted(m) for g, m in lazy.groups.items()} == \
        {g: sorted(m) for g, m in eager.groups.items()}
    knee = lazy.groups["joint_angles_deg"]["left_knee"]
    np.testing.assert_array_equal(knee, eager.groups["joint_angles_deg"]["left_knee"])
    assert knee.dtype == np.float64 and not knee.flags.writeable  # shared: read-only
    assert cache.stats().entries == 1  # one member read, the other ≈ 60 not
    np.testing.assert_array_equal(lazy.time_s, eager.time_s)
    np.testing.assert_array_equal(lazy.still_periods_s, eager.still_periods_s)
    for kind in ("joints", "euler", "orientation"):  # the same payloads as from the eager
        assert stored_series_payload(lazy, kind, max_points=300) == \
            stored_series_payload(eager, kind, max_points=300)
    small: ByteLRU[np.ndarray] = ByteLRU(knee.nbytes * 3)
    tight = open_npz(stored_file, small, "sha")
    for name in tight.groups["euler_deg"]:
        _ = tight.groups["euler_deg"][name]
    assert small.stats().bytes <= knee.nbytes * 3 and small.stats().evictions > 0


async def _ask(service: SeriesService, path: Path, windows: list[Any]) -> list[Any]:
    async def one(w: Any) -> Any:
        try:
            return json.loads(await service.series_json(str(path), "sha", "joints", 200, w))
        except SeriesBusyError as e:
            return e

    return list(await asyncio.gather(*(one(w) for w in windows)))


def test_the_service_works_a_window_out_once_and_bounds_its_queue(stored_file: Path) -> None:
    service = SeriesService(workers=1, queue=3, series_cache_bytes=MIB,
                            analysis_cache_bytes=16 * MIB)
    try:
        expected = stored_series_payload(load_npz(stored_file.read_bytes()), "joints",
                                         max_points=200, t_range=(1.0, 5.0))
        # twenty identical requests at once: one computation, twenty equal answers
        same = asyncio.run(_ask(service, stored_file, [(1.0, 5.0)] * 20))
        assert all(r == expected for r in same)
        assert service.computed == 1
        # eight distinct windows at once with room for three: the rest are refused at once
        # (503 at the route), not queued behind them
        got = asyncio.run(_ask(service, stored_file, [(0.0, 2.0 + i) for i in range(8)]))
        busy = [r for r in got if isinstance(r, SeriesBusyError)]
        assert len(busy) == 5 and service.computed == 1 + 3
        assert all(r["t_range"][0] == 0.0 for r in got if not isinstance(r, Exception))
        # what is kept stays within the budget, however many windows were asked
        for start in range(0, 10):
            asyncio.run(_ask(service, stored_file, [(start * 0.5, 12.0)]))
        assert service.payloads.stats().bytes <= MIB
    finally:
        service.close()


def test_the_series_route_answers_the_same_json_through_the_worker(tmp_path: Path) -> None:
    from _server import ServerProcess, synthetic_capture, wait_ready

    with ServerProcess(tmp_path / "data", env={"GAITDASH_SERIES_QUEUE": "2"}) as srv, \
            srv.client() as c:
        r = c.post("/api/sessions", files=[("file", ("w.cap", io.BytesIO(synthetic_capture(0))))])
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        assert wait_ready(c, sid)["state"] == "ready"
        # the file the server stored, read as before (whole, at once)
        stored = load_npz((srv.data_dir / "artifacts" / sid / "analysis.npz").read_bytes())
        for params in ({"kind": "joints"}, {"kind": "euler", "max_points": 50, "t0": 2,
                                            "t1": 6}):
            got = c.get(f"/api/sessions/{sid}/series", params=params)
            assert got.status_code == 200 and got.headers["content-type"] == \
                "application/json", got.text
            body = got.json()
            assert body["kind"] == params["kind"] and body["series"]
            window = (float(params["t0"]), float(params["t1"])) if "t0" in params else None
            assert body == json.loads(json.dumps(stored_series_payload(
                stored, str(params["kind"]), max_points=int(params.get("max_points", 2000)),
                t_range=window)))
        bad = c.get(f"/api/sessions/{sid}/series", params={"t0": 5, "t1": 1})
        assert bad.status_code == 422 and bad.json()["error"]["code"] == "bad_window"
