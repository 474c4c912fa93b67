"""The real NeuRA walk (seven Xsens MTw, Vicon) through the upload path: the issue's done-when
thresholds on the angles the page shows, and the Vicon truth's conventions and clean rule.

Thresholds today's main does not meet are ``xfail(strict=True)``: the day a fix meets one it
XPASSes, which fails, so the mark is turned into a plain test and the number stays guarded.
Data: ``../shared/data/neura-walk`` (L. Sy et al., IEEE TBME 2020), read in place.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # bench/ is not an installed package
    sys.path.insert(0, str(ROOT))

from bench import neura_walk as nw  # noqa: E402

pytestmark = pytest.mark.skipif(
    not nw.available(), reason=f"the neura-walk recording is not at {nw.neura_dir()} "
    "(../shared/data/neura-walk, or $GAITDASH_SHARED)")

NOT_YET = pytest.mark.xfail(strict=True, reason="issue 14: not met on main yet")


@pytest.fixture(scope="module")
def truth() -> nw.Truth:
    return nw.load_truth()


@pytest.fixture(scope="module")
def run() -> nw.UploadRun:
    """The trial through the upload path with the server's default filter form."""
    return nw.upload_analysis()


@pytest.fixture(scope="module")
def ev(run: nw.UploadRun, truth: nw.Truth) -> dict[str, Any]:
    return nw.evaluate(run, truth)


def _rmse(ev: dict[str, Any], joint: str, angle: str, method: str) -> float:
    value = ev[joint][angle]["methods"][method]["rmse_deg"]
    assert value is not None, f"{joint} {angle} {method}: nothing scored"
    return float(value)


# ------------------------------------------------------------------------- the done-when

@pytest.mark.parametrize("knee", [pytest.param("left_knee", marks=NOT_YET), "right_knee"])
def test_knee_flexion_better_of_9axis_and_no_magnetometer_within_6_deg(
        ev: dict[str, Any], knee: str) -> None:
    best = nw.knee_summary(ev)[knee]["better_of_9axis_and_no_mag_deg"]
    assert best is not None and best <= 6.0


# the page draws the hinge heading's adduction and rotation only (its flexion is the 9-axis
# line's twin)
@pytest.mark.parametrize(("knee", "method"), [
    (knee, method) for knee in ("left_knee", "right_knee")
    for method in ("9-axis", "no magnetometer")])
def test_every_knee_flexion_line_the_page_draws_within_10_deg(
        ev: dict[str, Any], knee: str, method: str) -> None:
    row = ev[knee]["flexion"]["methods"][method]
    assert row["drawn"]
    assert row["coverage"] == 1.0  # a line withheld on part of the walk is not "within"
    assert _rmse(ev, knee, "flexion", method) <= 10.0


@pytest.mark.parametrize(("joint", "angle"), [
    ("left_hip", "flexion"), ("right_hip", "flexion"),
    ("left_ankle", "dorsiflexion"), ("right_ankle", "dorsiflexion"),
])
def test_hip_and_ankle_flexion_within_8_deg_where_vicon_is_clean(
        ev: dict[str, Any], joint: str, angle: str) -> None:
    assert ev[joint][angle]["truth"] == "Vicon, clean"
    assert _rmse(ev, joint, angle, "9-axis") <= 8.0


def test_the_left_shanks_bad_heading_is_named(run: nw.UploadRun) -> None:
    """The left shank's magnetometer puts it ≈ 174° from its thigh (the 35°/40° knee of the
    first real walk): the body's constraints name it, its joints take the constraint heading,
    and no module of the right leg or the thighs is touched."""
    q = run.analysis.quality
    shank = q["left_shank"].heading_check
    assert shank is not None and shank.replaced and shank.reference == "left_thigh"
    assert abs(shank.deviation_deg["left_thigh"]) > 150.0
    for seg in ("left_thigh", "right_thigh", "right_shank", "right_foot"):
        chk = q[seg].heading_check
        assert chk is not None and not chk.replaced, seg
    assert any(n.startswith("Left shank (M3): its magnetometer heading contradicts")
               for n in run.analysis.notes)


def test_the_xsens_baseline_is_measured_beside_through_the_same_stage_2(
        ev: dict[str, Any]) -> None:
    """The issue's reference figures (Xsens filter through our stage 2: left knee ≈ 7.7°,
    right ≈ 3.6°) come out of the same harness."""
    assert 6.0 < _rmse(ev, "left_knee", "flexion", "Xsens filter") < 10.0
    assert _rmse(ev, "right_knee", "flexion", "Xsens filter") < 5.0
    assert all("Xsens filter" in ev[j][a]["methods"] for j in ev for a in ev[j])


# ------------------------------------------------------------------------------ the truth

def test_vicon_joint_arrays_are_the_xyz_cardan_angles_of_its_segments() -> None:
    """The established convention: segments are helical vectors (deg), each joint array the
    intrinsic X-Y-Z Cardan sequence of R_proxᵀ·R_dist (the ankle's x offset by 15°)."""
    c = nw.conventions()
    for joint, r in c["cardan_xyz_residual_deg"].items():
        assert r["max_abs_residual_deg"] < 0.01, joint
        expected = [15.0, 0.0, 0.0] if joint.endswith("ankle") else [0.0] * len(
            r["constant_offset_deg"])
        np.testing.assert_allclose(r["constant_offset_deg"], expected, atol=0.05)
    axes = c["segment_axes"]
    assert axes["Root: RASI-LASI"][0] < -0.99  # x points left
    assert axes["L_Femur: LKJC→LHJC"][1] > 0.99 and axes["R_Femur: RKJC→RHJC"][1] > 0.99  # y up
    assert axes["L_Foot: LHEE→LTOE"][2] > 0.98 and axes["R_Foot: RHEE→RTOE"][2] > 0.98  # z ahead


def test_vicon_flexion_in_our_convention_agrees_with_the_markers(truth: nw.Truth) -> None:
    """Signs and axes: the truth's flexion follows the marker-recomputed one on all six
    joints (the left ankle and knee least: Vicon's left leg model and the markers differ)."""
    c = nw.conventions()
    for joint, per in c["flexion_vs_markers"].items():
        assert per["planar"]["r"] > 0.9, joint
        limit = 3.0 if joint.startswith("right") or joint == "left_hip" else 7.0
        assert per["planar"]["rmse_deg"] < limit, joint
    # the planar flexion is Vicon's own for knee and ankle; at the left hip Vicon's X-Y-Z mixes
    planar = c["planar_vs_as_given_flexion_rmse_deg"]
    assert all(planar[j] < 0.01 for j in planar if not j.endswith("hip"))
    assert planar["left_hip"] > 5.0 and c["max_abs_middle_xyz_walk_deg"]["left_hip"] > 75.0


def test_the_truth_has_no_spike_where_vicons_xyz_locks(truth: nw.Truth) -> None:
    """At the turn (15.3–15.7 s) Vicon's own left hip x reaches ≈ 75° (its middle angle near
    90°); the truth's flexion there stays a walking hip's."""
    turn = (truth.time_s >= 15.3) & (truth.time_s <= 15.7)
    assert truth.vicon_as_given["left_hip"][turn, 0].max() > 50.0
    assert np.abs(truth.vicon["left_hip"][turn, 0]).max() < 20.0
    assert truth.scored["left_hip"][turn, 0].mean() > 0.8


def test_clean_shares_are_what_the_report_states(truth: nw.Truth) -> None:
    share = {j: m[truth.walk].mean(axis=0) for j, m in truth.scored.items()}
    assert share["left_knee"][0] == share["right_knee"][0] == 1.0  # the whole walk
    assert share["right_hip"][0] > 0.8 and share["left_hip"][0] > 0.7
    assert share["right_ankle"][0] > 0.9 and 0.1 < share["left_ankle"][0] < 0.5


def test_clean_rule_rejects_a_marker_gap_and_a_wrap_with_their_margin() -> None:
    v = dict(nw.load_vicon())
    v["LKNE"] = v["LKNE"].copy()
    v["LKNE"][1300:1320] = 0.0  # Vicon writes a gap as zeros: 13.00–13.19 s
    ankle = v["R_Tibia_R_Foot"].copy()
    ankle[1600:, 2] += 40.0  # a wrap-like jump at 16.00 s in Vicon's right ankle z (inversion)
    v["R_Tibia_R_Foot"] = ankle
    t = nw.truth_from_vicon(v)
    clean = nw.load_truth()
    margin = round(nw.CLEAN_MARGIN_S * nw.RATE_HZ)
    for joint in ("left_hip", "left_knee"):  # both read LKNE
        assert t.rejected[joint]["marker gap"][1300:1320].all()
        assert not t.scored[joint][1300 - margin:1320 + margin].any()
        assert clean.scored[joint][1300 - margin:1320 + margin, 0].all()
    assert t.rejected["right_ankle"]["wrap"][1600, 1]
    assert not t.scored["right_ankle"][1600 - margin:1600 + margin + 1, 1].any()
    assert clean.scored["right_ankle"][1600 - margin:1600 + margin + 1, 1].all()


# ------------------------------------------------------------------ the page's own numbers

def test_the_bench_reads_what_the_server_serves(tmp_path: Path, run: nw.UploadRun) -> None:
    """A real server, the seven files uploaded with the mapping: its ``/series`` at full
    resolution equals the bench's angles (to the payload's 1e-3° rounding)."""
    from _server import ServerProcess, wait_ready

    files = nw.imu_files()
    with ServerProcess(tmp_path / "data") as srv, srv.client() as c:
        r = c.post("/api/sessions", data={"mapping": json.dumps(nw.DEVICE_SEGMENTS)},
                   files=[("file", (p.name, p.read_bytes())) for p in files])
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        assert wait_ready(c, sid)["state"] == "ready"
        for method, (kind, _) in nw.METHODS.items():
            got = c.get(f"/api/sessions/{sid}/series",
                        params={"kind": kind, "max_points": 200_000}).json()
            assert set(got["series"]) == set(run.angles.series[method]), method
            for name, s in got["series"].items():
                cols, arr = run.angles.series[method][name]
                assert tuple(s["columns"]) == cols
                served = np.array([[np.nan if x is None else x for x in s["values"][col]]
                                   for col in cols]).T
                np.testing.assert_allclose(served, arr, atol=2e-3, err_msg=f"{method} {name}")


def test_evaluate_takes_an_analysis_too(run: nw.UploadRun, ev: dict[str, Any],
                                        truth: nw.Truth) -> None:
    """Straight from the Analysis (no storage round trip) the figures differ only by the
    page's float32 / 1e-3° rounding."""
    direct = nw.evaluate(run.analysis, truth)
    for joint, per in ev.items():
        for angle, row in per.items():
            for method, s in row["methods"].items():
                d = direct[joint][angle]["methods"][method]["rmse_deg"]
                assert (d is None) == (s["rmse_deg"] is None)
                if d is not None:
                    assert d == pytest.approx(s["rmse_deg"], abs=0.01), (joint, angle, method)


@pytest.mark.parametrize("side", ["left", "right"])
def test_the_hinge_flexion_cannot_run_away_even_with_the_gyro_axes(side: str) -> None:
    """Seel's gyro-identified axes are wrong on this walk (the thighs roll on their long
    axes) and the flexion once ran to 1048° (left) and 365° (right): the accelerometer angle,
    unwrapped on its own, counted whole turns. Pulled within ±180° of the prediction it
    stays a knee angle whatever the axes: inside −20…120° and back near zero at the end
    stand (measured −3…76° and 0.9°, −13…58° and −5.4°)."""
    from app.importers.registry import import_files
    from fusion.joint_axis import hinge_flexion

    files = sorted((nw.neura_dir() / "imu").glob("*.txt"))
    rec = import_files(files, [f.name for f in files],
                       options={"mapping": nw.DEVICE_SEGMENTS}).recording
    th, sh = rec.modules[f"{side}_thigh"], rec.modules[f"{side}_shank"]
    g1, a1, g2, a2 = th.gyro_rates(), th.specific_force(), sh.gyro_rates(), sh.specific_force()
    assert g1 is not None and a1 is not None and g2 is not None and a2 is not None
    t = th.time_s
    still = (int(np.searchsorted(t, 2.0)), int(np.searchsorted(t, 9.0)))
    f = hinge_flexion(g1, a1, g2, a2, 100.0, still=still).flexion_deg
    assert float(f.min()) > -20.0 and float(f.max()) < 120.0
    end = (t > 22.0) & (t < 24.5)
    assert abs(float(np.mean(f[end]))) < 10.0


def test_a_vendor_filters_own_heading_is_not_reported_as_disagreement(
        run: nw.UploadRun) -> None:
    """The Xsens filter keeps its own heading reference per sensor: constant offsets of up to
    115° to ours (the left shank's and foot's). The segment agreement removes each sensor's
    constant (stating it), so what remains is disagreement about motion (was a yaw RMSE of
    122° at the left shank, a knee 'internal rotation RMSE' of 110°); the joint agreement
    compares the vendor's joint angles as they are, through its own alignment."""
    an = run.analysis
    for seg, ag in an.reference_agreement.items():
        assert ag.heading_offset_deg is not None, seg
        assert ag.geodesic_rmse_deg < 10.0, (seg, ag.geodesic_rmse_deg)
    assert abs(an.reference_agreement["left_foot"].heading_offset_deg or 0.0) > 90.0
    for joint, per in an.joint_agreement.items():
        for angle, st in per.items():
            assert st.rmse < 15.0, (joint, angle, st.rmse)
