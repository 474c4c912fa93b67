"""Gaps in time (issue 14, item 8): timestamps that jump, rows dropped, missing samples.

The CSVs are the synthetic walk (seed 0, clean profile, 200 Hz) exported through the
project's CSV format with the timestamps of rows ≥ 1200 (6 s, mid-walk) shifted by the gap,
the data unchanged, read by the upload importer and analysed in the server's form
(``FilterSettings.extended()``, no calibration records).
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from app.importers.csv_format import import_csv, recording_to_csv
from app.importers.xsens import load_xsens_recording
from fusion import Analysis, DoubleStageFilter, FilterSettings, analyse_recording, kernel
from fusion.filter import FilterState
from fusion.gaps import find_gaps
from fusion.joint_axis import HingeFlexionTracker, hinge_flexion
from fusion.recording import Recording
from fusion.rest import detect_still
from fusion.synthetic import walk

ROW = 1200
GAPS_S = (0.5, 5.0, 60.0, 3600.0)


@cache
def _walk_csv() -> str:
    return recording_to_csv(walk(seed=0, profile="clean").recording)


def gap_csv(gap_s: float) -> bytes:
    """The walk's CSV with the timestamps of rows ≥ ROW shifted by ``gap_s``."""
    lines = _walk_csv().splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("time_s"))
    out = lines[:head + 1]
    for k, line in enumerate(lines[head + 1:]):
        if k >= ROW:
            t, rest = line.split(",", 1)
            line = f"{float(t) + gap_s:.9g},{rest}"
        out.append(line)
    return ("\n".join(out) + "\n").encode()


@cache
def _base() -> Analysis:
    return analyse_recording(import_csv(_walk_csv().encode(), filename="walk.csv"),
                             FilterSettings.extended())


def _worst_after(a: Analysis, rows: np.ndarray, base_rows: np.ndarray) -> dict[str, float]:
    base = _base()
    out = {}
    for j, v in a.joint_angles_deg.items():
        d = (v[rows] - base.joint_angles_deg[j][base_rows] + 180.0) % 360.0 - 180.0
        out[j] = float(np.max(np.abs(d)))
    return out


@pytest.mark.parametrize("gap_s", GAPS_S)
def test_joint_angles_after_a_gap_stay_within_2_deg_of_the_gap_free_run(gap_s: float) -> None:
    """Before: every gap was integrated at the gyro's last rate (0.5 s: 82.5° at the left hip;
    5 s, 60 s, 1 h: 158–180°). Now the 0.5 s gap re-initialises like the others (longer than
    the 0.1 s bridge), from the next seconds' mean force and field with the heading offset
    kept: worst joint angle 1.7° (right hip adduction) for all four."""
    rec = import_csv(gap_csv(gap_s), filename="gap.csv")
    a = analyse_recording(rec, FilterSettings.extended())
    n = a.time_s.size
    worst = _worst_after(a, np.arange(ROW, n), np.arange(ROW, n))
    assert len(worst) == 6 and max(worst.values()) < 2.0, worst
    for knee, v in a.constraint_knee_flexion_deg.items():  # the hinge's flexion: restarted
        d = np.abs(v[ROW:] - _base().constraint_knee_flexion_deg[knee][ROW:])
        assert float(d.max()) < 2.5, (knee, float(d.max()))
    assert not a.withheld


@pytest.mark.parametrize("gap_s", [0.5, 3600.0])
def test_the_gap_is_counted_reported_and_spanned(gap_s: float) -> None:
    rec = import_csv(gap_csv(gap_s), filename="gap.csv")
    report = rec.metadata["import_report"]
    assert any(w.startswith("time_s jumps 1 time(s)") for w in report["warnings"])
    tg = report["time_gaps"]
    assert tg["gaps"] == 1 and tg["gaps_reinitialised"] == 1
    assert tg["longest_gap_s"] == pytest.approx(gap_s, abs=1e-6)
    assert tg["list"][0]["line"] > ROW  # the file's line of the first row after the gap
    a = analyse_recording(rec, FilterSettings.extended())
    t = a.time_s
    assert a.gap_spans_s == ((pytest.approx(t[ROW - 1]), pytest.approx(t[ROW])),)
    for q in a.quality.values():
        assert (q.gaps, q.gaps_reinitialised) == (1, 1)
        assert q.gap_missing_s == pytest.approx(gap_s, abs=1e-6)
        assert q.longest_gap_s == pytest.approx(gap_s, abs=1e-6)
    assert any("gap(s) in time longer than the filter bridges in every module" in n
               for n in a.notes)
    for a0, b0 in a.still_periods_s:  # no rest lasts through the gap
        assert not (a0 < t[ROW - 1] and b0 >= t[ROW])


def test_a_gap_free_csv_reports_no_gap() -> None:
    rec = import_csv(_walk_csv().encode(), filename="walk.csv")
    assert rec.metadata["import_report"]["time_gaps"]["gaps"] == 0
    a = _base()
    assert a.gap_spans_s == () and all(q.gaps == 0 for q in a.quality.values())


# ------------------------------------------------------------------ rows lost (the body moved)

def _drop(rec: Recording, start: int, count: int) -> tuple[Recording, np.ndarray]:
    keep = np.ones(rec.modules["pelvis"].n_samples, bool)
    keep[start:start + count] = False
    idx = np.flatnonzero(keep)
    names = ("time_s", "gyr_rad_s", "gyr_increment_rad", "acc_m_s2", "vel_increment_m_s", "mag",
             "ref_quat", "gyr_valid", "acc_valid", "mag_valid", "ref_valid")
    mods = {seg: replace(s, **{k: None if getattr(s, k) is None else getattr(s, k)[idx]
                               for k in names})
            for seg, s in rec.modules.items()}
    return replace(rec, modules=mods), idx


@pytest.mark.parametrize("lost_ms,bridged,limit_deg", [(50, True, 1.0), (300, False, 4.0)])
def test_a_radio_drop_is_bridged_when_short_and_re_initialised_when_long(
        lost_ms: int, bridged: bool, limit_deg: float) -> None:
    """Rows removed mid-walk (the body moved meanwhile). Measured against the gap-free run:
    50 ms bridged, 0.5°; 300 ms re-initialised, 3.1° (bridged it would be 70°)."""
    rec, idx = _drop(walk(seed=0, profile="clean").recording, ROW, lost_ms // 5)
    a = analyse_recording(rec, FilterSettings.extended())
    post = np.flatnonzero(idx >= ROW)
    worst = _worst_after(a, post, idx[post])
    assert max(worst.values()) < limit_deg, worst
    assert all(q.gaps_reinitialised == (0 if bridged else 1) for q in a.quality.values())
    if not bridged:
        bridging = analyse_recording(rec, FilterSettings.extended(gap_bridge_max_s=1.0))
        assert max(_worst_after(bridging, post, idx[post]).values()) > 20.0


# ------------------------------------------------------------------ Xsens counter gaps

def _xsens_file(path: Path, sig: object, counters: np.ndarray, rows: np.ndarray) -> None:
    head = ("// Start Time: Unknown\n// Update Rate: 200.0Hz\n// Coordinate system: ENU\n"
            "PacketCounter\tAcc_X\tAcc_Y\tAcc_Z\tGyr_X\tGyr_Y\tGyr_Z\tMag_X\tMag_Y\tMag_Z\n")
    data = np.column_stack([sig.acc_m_s2, sig.gyr_rad_s, sig.mag / 50.0])  # type: ignore[attr-defined]
    body = "".join(f"{c}\t" + "\t".join(f"{v:.7g}" for v in data[r]) + "\n"
                   for c, r in zip(counters, rows, strict=True))
    path.write_text(head + body)


def test_an_xsens_recording_with_counter_gaps_analyses(tmp_path: Path) -> None:
    """Missing counters become missing rows on the common grid (NaN): a single lost sample is
    bridged, the right shank's lost second re-initialises it; the joint angles after it stay
    within 6° of the same files without gaps (measured 5.3° at the right knee's flexion just
    after, 0.6° at the end: the body moved in the lost second, and the walk stops within
    the re-initialisation's 3 s window, which tilts its mean force), and the lost second
    shows."""
    rec0 = walk(seed=0, profile="clean").recording
    n = rec0.modules["pelvis"].n_samples
    files, full = {}, {}
    for k, (seg, sig) in enumerate(rec0.modules.items()):
        rows = np.arange(n)
        _xsens_file(tmp_path / f"full_{k}.txt", sig, 1000 + rows, rows)
        full[seg] = tmp_path / f"full_{k}.txt"
        keep = np.ones(n, bool)
        keep[300 + 50 * k] = False  # one counter lost per module
        if seg == "right_shank":
            keep[ROW:ROW + 200] = False  # a second lost
        _xsens_file(tmp_path / f"gaps_{k}.txt", sig, 1000 + rows[keep], rows[keep])
        files[seg] = tmp_path / f"gaps_{k}.txt"
    settings = FilterSettings.extended()
    base = analyse_recording(load_xsens_recording(full), settings)
    a = analyse_recording(load_xsens_recording(files), settings)
    q = a.quality["right_shank"]
    assert (q.gaps, q.gaps_reinitialised) == (2, 1)
    assert q.longest_gap_s == pytest.approx(1.0)
    assert all(a.quality[s].gaps == 1 for s in a.quality if s != "right_shank")
    t = a.time_s
    assert a.gap_spans_s == ((pytest.approx(t[ROW - 1]), pytest.approx(t[ROW + 200])),)
    lost = slice(ROW + 21, ROW + 200)  # beyond the 0.1 s bridge the orientation is unknown
    assert np.all(np.isnan(a.sensor_quat["right_shank"][lost]))
    for j in ("right_knee", "right_ankle", "left_knee"):
        after = slice(ROW + 200, None)
        d = (a.joint_angles_deg[j][after] - base.joint_angles_deg[j][after] + 180) % 360 - 180
        assert float(np.max(np.abs(d))) < 6.0, (j, float(np.max(np.abs(d))))


# ------------------------------------------------------------------ the filter itself

def _motion(n: int = 3000, seed: int = 3) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 200.0
    gyr = 0.8 * np.sin(np.outer(t, [0.7, 1.3, 0.4]) + [0.0, 1.0, 2.0])  # noqa: RUF005
    acc = np.tile([0.3, -0.2, 9.7], (n, 1)) + rng.normal(0, 0.05, (n, 3))
    mag = np.tile([5.0, 18.0, -42.0], (n, 1)) + rng.normal(0, 0.3, (n, 3))
    dt = np.full(n, 1 / 200.0)
    dt[0] = 0.0
    dt[1000] = 5.0  # a timestamp jump
    gyr[2000:2100] = np.nan  # half a second of missing rows
    return {"gyr": gyr, "acc": acc, "mag": mag, "dt": dt}


def test_chunked_streaming_equals_batch_across_gaps() -> None:
    d = _motion()
    s = FilterSettings.extended()
    one = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0])
    q1 = one.update(d["gyr"], d["acc"], d["mag"], d["dt"])
    assert one.diagnostics.gaps == 2  # both re-initialised, from one sample each
    assert np.all(np.isnan(q1[2021:2100])) and np.all(np.isfinite(q1[2100:]))
    for cuts in ([1000], [999, 1001, 2050], list(range(0, 3000, 7))):
        f = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0])
        edges = [0, *cuts, 3000]
        parts = []
        for a, b in pairwise(edges):
            if b > a:
                parts.append(f.update(d["gyr"][a:b], d["acc"][a:b], d["mag"][a:b], d["dt"][a:b]))
                f.restore(FilterState.from_dict(f.state.to_dict()))
        np.testing.assert_array_equal(np.concatenate(parts), q1)


@pytest.mark.parametrize("use_mag", [True, False])
def test_the_batch_door_resets_what_the_kernel_resets(use_mag: bool) -> None:
    """``reinitialise(q)`` + Δt 0 at the sample after the gap gives the kernel's own
    re-initialisation (same start q): the two reset lists agree."""
    d = _motion()
    s = FilterSettings.extended()
    mag = d["mag"] if use_mag else None
    own = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0], use_magnetometer=use_mag)
    q_own = own.update(d["gyr"][:1500], d["acc"][:1500], None if mag is None else mag[:1500],
                       d["dt"][:1500])
    door = DoubleStageFilter(s, initial_orientation=[1, 0, 0, 0], use_magnetometer=use_mag)
    door.update(d["gyr"][:1000], d["acc"][:1000], None if mag is None else mag[:1000],
                d["dt"][:1000])
    door.reinitialise(q_own[1000])
    dt = d["dt"][1000:1500].copy()
    dt[0] = 0.0
    q_door = door.update(d["gyr"][1000:1500], d["acc"][1000:1500],
                         None if mag is None else mag[1000:1500], dt)
    np.testing.assert_allclose(q_door, q_own[1000:1500], atol=1e-12)


def test_gap_free_runs_leave_the_new_state_entries_zero() -> None:
    d = _motion()
    f = DoubleStageFilter(FilterSettings.extended(), initial_orientation=[1, 0, 0, 0])
    f.update(d["gyr"][:900], d["acc"][:900], d["mag"][:900], d["dt"][:900])
    assert f.state.vector[kernel.S_GYR_AGE] == 0.0 and f.state.vector[kernel.S_REINIT] == 0.0
    v3 = {"version": 3, "vector": f.state.vector[:kernel.S_GYR_AGE].tolist()}
    np.testing.assert_array_equal(FilterState.from_dict(v3).vector, f.state.vector)


def test_without_a_magnetometer_the_joint_angles_after_a_long_gap_are_withheld() -> None:
    rec = import_csv(gap_csv(5.0), filename="gap.csv")
    rec = replace(rec, modules={seg: replace(s, mag=None, mag_valid=None)
                                for seg, s in rec.modules.items()})
    a = analyse_recording(rec, FilterSettings.extended())
    for v in a.joint_angles_deg.values():
        assert np.all(np.isfinite(v[:ROW])) and np.all(np.isnan(v[ROW:]))
    assert any("no magnetometer to re-initialise the heading" in n for n in a.notes)


# ------------------------------------------------------------------ nothing else crosses a gap

def test_a_rest_does_not_last_through_a_gap() -> None:
    n = 400  # 2 s of stillness at 200 Hz, a gap of an hour after the first 0.6 s
    rng = np.random.default_rng(0)
    gyr = rng.normal(0, 0.002, (n, 3))
    acc = np.tile([0.0, 0.0, 9.81], (n, 1)) + rng.normal(0, 0.01, (n, 3))
    t = np.arange(n) / 200.0
    assert detect_still(gyr, acc, t) == [(0, n)]
    t[120:] += 3600.0
    assert detect_still(gyr, acc, t) == [(120, n)]  # 1.4 s after; 0.6 s before is too short


def test_find_gaps_sees_jumps_and_missing_rows_alike() -> None:
    t = np.arange(100) / 100.0
    t[50:] += 2.0
    gyr = np.zeros((100, 3))
    gyr[70:75] = np.nan
    g = find_gaps(t, gyr, bridge_max_s=0.1)
    assert [(x.index, round(x.missing_s, 6), x.reinitialised) for x in g] == [
        (50, 2.0, True), (75, 0.05, False)]


def test_the_live_hinge_tracker_does_not_integrate_across_a_gap() -> None:
    """Before: the tracker integrated the rate over the whole interval (an hour here: the
    angle wrapped anywhere). Now it takes the accelerometer's angle after the gap."""
    w = walk(seed=0, profile="clean")
    th, sh = w.recording.modules["right_thigh"], w.recording.modules["right_shank"]
    g1, a1, g2, a2 = th.gyro_rates(), th.specific_force(), sh.gyro_rates(), sh.specific_force()
    assert g1 is not None and a1 is not None and g2 is not None and a2 is not None
    rest = int(np.searchsorted(w.time_s, w.events.still_end_s - 0.5))
    cut = int(np.searchsorted(w.time_s, w.events.still_end_s + 3.0))
    start = hinge_flexion(g1[:cut], a1[:cut], g2[:cut], a2[:cut], 200.0, still=(0, rest))
    tr = HingeFlexionTracker(start, a1[:rest].mean(axis=0), a2[:rest].mean(axis=0),
                             g1[cut - 1], g2[cut - 1])
    dt = np.full(g1.shape[0] - cut, 1 / 200.0)
    dt[0] = 3600.0
    tail = tr.update(g1[cut:], a1[cut:], g2[cut:], a2[cut:], dt)
    truth = w.truth.joint_angles_deg["right_knee"][cut:, 0]
    assert float(np.sqrt(np.mean((tail[200:] - truth[200:]) ** 2))) < 3.0
