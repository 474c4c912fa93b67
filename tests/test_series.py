"""app.series: min/max decimation keeps every peak, stays within budget, in time order, with
NaN gaps; the dashboard payloads are JSON and carry real samples."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from app.analysis_store import analysis_to_npz, load_npz
from app.series import (
    KINDS,
    decimate_minmax,
    decimation_indices,
    series_payload,
    stored_series_payload,
)
from fusion import Analysis
from fusion.conventions import JOINTS, SEGMENTS


def _rows_of(t_out: np.ndarray, t: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(t, t_out)
    assert np.array_equal(t[idx], t_out), "output times are not input sample times"
    return idx


def _check(t: np.ndarray, y: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Every guarantee of decimate_minmax, on one input."""
    t_out, y_out = decimate_minmax(t, y, max_points)
    assert len(t_out) <= max_points
    assert y_out.shape == (len(t_out), *y.shape[1:])
    assert np.all(np.diff(t_out) > 0), "not strictly in time order"
    idx = _rows_of(t_out, t)
    np.testing.assert_array_equal(y_out, y[idx])  # real samples, unaltered
    y2 = y.reshape(len(y), -1)
    out2 = y_out.reshape(len(y_out), -1)
    for c in range(y2.shape[1]):
        col = y2[:, c]
        if np.all(np.isnan(col)):
            continue
        assert np.nanmin(out2[:, c]) == np.nanmin(col), f"column {c}: global min lost"
        assert np.nanmax(out2[:, c]) == np.nanmax(col), f"column {c}: global max lost"
    assert t_out[0] == t[0] and t_out[-1] == t[-1], "the plot must span the recording"
    return t_out, y_out


@pytest.mark.parametrize("k", [1, 3, 4])
@pytest.mark.parametrize("max_points", [10, 101, 2000])
def test_global_extremes_length_and_order(k: int, max_points: int) -> None:
    rng = np.random.default_rng(k * 1000 + max_points)
    n = 20_000
    t = np.arange(n) / 200.0
    y = np.cumsum(rng.normal(size=(n, k)), axis=0)
    if max_points < 2 * k + 2:
        with pytest.raises(ValueError, match="needs"):
            decimate_minmax(t, y, max_points)
        return
    t_out, _ = _check(t, y, max_points)
    if max_points >= 100:
        assert len(t_out) > max_points * 0.9  # the budget is used, not wasted


def test_single_sample_spike_survives() -> None:
    """A heel strike: one sample in 120 000, 30 g above a 1 g walk."""
    n = 120_000
    t = np.arange(n) / 200.0
    y = np.column_stack([np.sin(t * 2 * np.pi), np.cos(t * 2 * np.pi), np.zeros(n)])
    y[77_777, 2] = 30.0
    y[12_345, 2] = -5.0
    t_out, y_out = _check(t, y, 500)
    assert 30.0 in y_out[:, 2] and -5.0 in y_out[:, 2]
    assert t[77_777] in t_out


def test_peaks_of_every_bucket_survive() -> None:
    """Not only the global extremes: the peak of every stride (one per 120-sample bucket at
    this budget) is kept, each at its own height."""
    n, max_points = 12_000, 202  # one column: at least 100 buckets of 120 samples
    t = np.arange(n) / 200.0
    y = np.zeros(n)
    peaks = np.arange(60, n, 120)
    y[peaks] = 60.0 + np.arange(peaks.size) % 7
    t_out, y_out = _check(t, y, max_points)
    np.testing.assert_array_equal(t_out[y_out >= 60.0], t[peaks])
    np.testing.assert_array_equal(y_out[y_out >= 60.0], y[peaks])


def test_nan_gap_is_kept_as_a_gap() -> None:
    n = 40_000
    t = np.arange(n) / 200.0
    y = np.column_stack([np.sin(t), np.cos(t)])
    y[10_000:20_000, 0] = np.nan  # a 50 s dropout of one channel, many buckets wide
    y[30_000:30_010, 1] = np.nan  # a short one, inside one bucket: min/max cover it
    t_out, y_out = _check(t, y, 400)
    in_gap = (t_out >= t[10_000]) & (t_out < t[20_000])
    assert in_gap.any(), "no sample at all in the gap: the plot would draw across it"
    assert np.all(np.isnan(y_out[in_gap, 0])), "a value inside the gap"
    assert np.all(np.isfinite(y_out[in_gap, 1])), "the other channel has data there"
    # A point on each side of the gap, so the line stops at its edges rather than mid-bucket.
    assert np.any(np.isfinite(y_out[t_out < t[10_000], 0]))
    assert np.any(np.isfinite(y_out[t_out >= t[20_000], 0]))


def test_all_nan_column_and_all_nan_series() -> None:
    t = np.arange(1000) / 100.0
    y = np.column_stack([np.full(1000, np.nan), np.arange(1000.0)])
    t_out, y_out = _check(t, y, 50)
    assert np.all(np.isnan(y_out[:, 0]))
    t_out, y_out = decimate_minmax(t, np.full(1000, np.nan), 50)
    assert 0 < len(t_out) <= 50 and np.all(np.isnan(y_out))


def test_infinities_are_values() -> None:
    t = np.arange(1000.0)
    y = np.zeros(1000)
    y[400] = np.inf
    y[600] = -np.inf
    y[100:200] = np.nan
    _, y_out = _check(t, y, 40)
    assert np.inf in y_out and -np.inf in y_out


@pytest.mark.parametrize("n", [0, 1, 2, 50, 2000])
def test_small_inputs_unchanged(n: int) -> None:
    t = np.arange(n) / 200.0
    y = np.random.default_rng(n).normal(size=(n, 3))
    t_out, y_out = decimate_minmax(t, y, 2000)
    np.testing.assert_array_equal(t_out, t)
    np.testing.assert_array_equal(y_out, y)
    assert decimation_indices(y, 2000).tolist() == list(range(n))


def test_unsorted_times_are_sorted() -> None:
    rng = np.random.default_rng(3)
    t = rng.permutation(5000).astype(float)
    y = rng.normal(size=5000)
    t_out, y_out = decimate_minmax(t, y, 100)
    order = np.argsort(t)
    t_sorted, y_sorted = _check(t[order], y[order], 100)
    np.testing.assert_array_equal(t_out, t_sorted)
    np.testing.assert_array_equal(y_out, y_sorted)


def test_bad_arguments() -> None:
    t = np.arange(100.0)
    with pytest.raises(ValueError):
        decimate_minmax(t, np.zeros(99), 10)
    with pytest.raises(ValueError):
        decimate_minmax(t, np.zeros(100), 0)
    with pytest.raises(ValueError):
        decimate_minmax(np.where(t == 5, np.nan, t), np.zeros(100), 10)
    with pytest.raises(ValueError, match="needs ≥ 8"):
        decimate_minmax(t, np.zeros((100, 3)), 7)


@settings(max_examples=150, deadline=None)
@given(y=hnp.arrays(np.float64, st.tuples(st.integers(1, 600), st.integers(1, 4)),
                    elements=st.one_of(st.floats(-1e6, 1e6), st.just(np.nan))),
       max_points=st.integers(10, 300))
def test_property_guarantees(y: np.ndarray, max_points: int) -> None:
    t = np.arange(len(y)) * 0.005
    _check(t, y, max_points)


def test_ten_minutes_at_200_hz_to_2000_points() -> None:
    n = 10 * 60 * 200
    rng = np.random.default_rng(0)
    t = np.arange(n) / 200.0
    y = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    y[rng.integers(0, n, 40), 0] = 500.0  # spikes
    t0 = time.perf_counter()
    t_out, _ = decimate_minmax(t, y, 2000)
    elapsed = time.perf_counter() - t0
    print(f"\n10 min at 200 Hz, 3 columns ({n} samples) → {len(t_out)} points in "
          f"{elapsed * 1000:.1f} ms")
    _check(t, y, 2000)


# ------------------------------------------------------------------------------ payloads

@pytest.mark.parametrize("kind", KINDS)
def test_payload_is_json_with_real_samples(walk_analysis: Analysis, kind: str) -> None:
    a = walk_analysis
    p = series_payload(a, kind, max_points=300)
    text = json.dumps(p, allow_nan=False)  # NaN/inf would be invalid JSON
    assert json.loads(text) == p
    assert p["kind"] == kind and p["n_samples"] == a.time_s.size
    field = {"orientation": a.sensor_quat, "segments": a.segment_quat,
             "euler": a.euler_deg, "joints": a.joint_angles_deg,
             "trajectory": a.trajectories, "reference_euler": a.reference_euler_deg,
             "reference_joints": a.reference_joint_angles_deg,
             "reference_segments": a.reference_segment_quat,
             "constraint_knees": a.constraint_knee_flexion_deg,
             "hinge_knees": a.constraint_knee_angles_deg}[kind]
    assert field, f"the walk's analysis has no {kind}"
    assert list(p["series"]) == list(field)
    for name, s in p["series"].items():
        full = field[name] if field[name].ndim == 2 else field[name][:, None]
        assert s["decimated"] and 0 < len(s["time_s"]) <= 300
        assert s["time_s"] == sorted(s["time_s"])
        idx = np.searchsorted(a.time_s, np.asarray(s["time_s"]) - 5e-5)
        np.testing.assert_allclose(a.time_s[idx], s["time_s"], atol=5e-5)
        got = np.column_stack([s["values"][c] for c in s["columns"]])
        np.testing.assert_allclose(got, full[idx], atol=1e-3)  # the samples themselves
        tol = 10.0 ** -(5 if kind in ("orientation", "segments", "reference_segments",
                                      "trajectory") else 3)
        np.testing.assert_allclose(got.max(axis=0), full.max(axis=0), atol=tol)
        np.testing.assert_allclose(got.min(axis=0), full.min(axis=0), atol=tol)
        if kind in ("orientation", "segments"):
            assert s["columns"] == ["w", "x", "y", "z"]
            np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-5)


def test_payload_names_and_columns(walk_analysis: Analysis) -> None:
    joints = series_payload(walk_analysis, "joints", max_points=100)
    assert list(joints["series"]) == [j.name for j in JOINTS]
    assert joints["series"]["left_ankle"]["columns"] == ["dorsiflexion", "inversion",
                                                        "internal_rotation"]
    assert joints["unit"] == "deg"
    euler = series_payload(walk_analysis, "euler", max_points=100, segments=["left_shank"])
    assert list(euler["series"]) == ["left_shank"]
    assert euler["series"]["left_shank"]["columns"] == ["x_roll", "y_pitch", "z_yaw"]
    assert list(series_payload(walk_analysis, "trajectory", max_points=100)["series"]) == \
        list(SEGMENTS)


def test_payload_nan_becomes_null(walk_analysis: Analysis) -> None:
    knee = walk_analysis.joint_angles_deg["left_knee"].copy()
    knee[500:900, 0] = np.nan
    a = Analysis(**{**walk_analysis.__dict__,
                    "joint_angles_deg": {**walk_analysis.joint_angles_deg, "left_knee": knee}})
    s = series_payload(a, "joints", max_points=200, segments=["left_knee"])["series"]["left_knee"]
    flex = s["values"]["flexion"]
    t = np.asarray(s["time_s"])
    gap = (t >= a.time_s[500]) & (t < a.time_s[900])
    assert gap.any() and all(flex[i] is None for i in np.flatnonzero(gap))
    assert all(v is not None for v in s["values"]["adduction"])
    json.dumps(s, allow_nan=False)


def test_payload_zoom_window_and_errors(walk_analysis: Analysis) -> None:
    a = walk_analysis
    p = series_payload(a, "joints", max_points=1000, t_range=(4.0, 6.0))
    s = p["series"]["right_knee"]
    assert p["t_range"][0] >= 4.0 and p["t_range"][1] <= 6.0
    assert not s["decimated"] and len(s["time_s"]) == p["n_samples"] == 401  # 2 s at 200 Hz
    assert min(s["time_s"]) >= 4.0 and max(s["time_s"]) <= 6.0
    small = series_payload(a, "joints", max_points=1000, t_range=(100.0, 200.0))
    assert small["n_samples"] == 0 and small["t_range"] is None
    assert small["series"]["right_knee"]["time_s"] == []
    with pytest.raises(ValueError, match="unknown kind"):
        series_payload(a, "velocity", max_points=100)
    with pytest.raises(ValueError, match="available"):
        series_payload(a, "joints", max_points=100, segments=["pelvis"])
    with pytest.raises(ValueError):
        series_payload(a, "joints", max_points=100, t_range=(5.0, 4.0))


@pytest.mark.parametrize("kind", KINDS)
def test_stored_payload_matches(walk_analysis: Analysis, kind: str) -> None:
    """From the server's .npz artifact (float32): the same series and the same envelope."""
    stored = load_npz(analysis_to_npz(walk_analysis))
    ours = series_payload(walk_analysis, kind, max_points=400)
    theirs = stored_series_payload(stored, kind, max_points=400)
    assert json.loads(json.dumps(theirs, allow_nan=False)) == theirs
    assert list(theirs["series"]) == list(ours["series"])
    assert theirs["n_samples"] == ours["n_samples"] and theirs["t_range"] == ours["t_range"]
    for name, s in theirs["series"].items():
        for c in s["columns"]:
            mine = ours["series"][name]["values"][c]
            assert max(s["values"][c]) == pytest.approx(max(mine), abs=2e-3)
            assert min(s["values"][c]) == pytest.approx(min(mine), abs=2e-3)
