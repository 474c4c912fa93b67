"""The bench scripts run on their smallest inputs, and the peers' frame conversions hold."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # bench/ is not an installed package
    sys.path.insert(0, str(ROOT))

from bench import (  # noqa: E402
    accuracy,
    broad,
    knee_disturbance,
    neura_walk,
    peers,
    synthetic,
    throughput,
    tune,
    xsens_agreement,
)
from bench._common import filter_available, vary_settings  # noqa: E402
from fusion.rotations import (  # noqa: E402
    quat_about_z,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    rotate,
)

SHARED = Path(os.environ.get("GAITDASH_SHARED", ROOT.parent / "shared"))
BROAD = SHARED / "data" / "broad"
needs_broad = pytest.mark.skipif(not BROAD.is_dir(), reason=f"BROAD not found at {BROAD}")
needs_xsens = pytest.mark.skipif(not (SHARED / "data" / "xsens-opensim").is_dir(),
                                 reason="shared Xsens exports not found")
needs_neura = pytest.mark.skipif(not neura_walk.available(),
                                 reason=f"neura-walk not found at {neura_walk.neura_dir()}")
needs_filter = pytest.mark.skipif(not filter_available(),
                                  reason="fusion.estimate_orientation not available yet")


# ------------------------------------------------------------------------------ the metric

def test_metric_separates_heading_and_inclination() -> None:
    ref = quat_from_rotvec(np.array([[0.3, -0.2, 1.0]]))
    heading = quat_multiply(quat_about_z(np.radians(10.0)), ref)  # earth-frame yaw error
    tilt = quat_multiply(quat_from_rotvec(np.array([np.radians(5.0), 0.0, 0.0])), ref)
    e = {k: np.degrees(v) for k, v in broad.error_angles(heading, ref).items()}
    assert e["total"][0] == pytest.approx(10.0) and e["heading"][0] == pytest.approx(10.0)
    assert e["inclination"][0] == pytest.approx(0.0, abs=1e-6)
    e = {k: np.degrees(v) for k, v in broad.error_angles(tilt, ref).items()}
    assert e["inclination"][0] == pytest.approx(5.0) and e["heading"][0] == pytest.approx(0.0)
    # the sign of the estimate's quaternion does not matter
    assert np.degrees(broad.error_angles(-heading, ref)["total"][0]) == pytest.approx(10.0)


def test_vary_settings_coerces_by_field_kind() -> None:
    @dataclasses.dataclass(frozen=True)
    class S:
        gain: float = 1.0
        steps: int = 2
        on: bool = True
        mode: str = "a"

    s = vary_settings(S(), {"gain": "0.25", "steps": "3", "on": "false", "mode": "b"})
    assert s == S(0.25, 3, False, "b")
    with pytest.raises(ValueError, match="unknown FilterSettings field"):
        vary_settings(S(), {"nope": "1"})


# ------------------------------------------------------------------- peer frame conversions

@pytest.fixture(scope="module")
def still_start() -> broad.Trial:
    """Trial 01's first 3000 samples (≈ 10 s): the sensor rests before the movement."""
    t = broad.load_trial(broad.select_trials(broad.list_trials(BROAD), [1])[0])
    assert not t.movement[:3000].any()
    k = slice(0, 3000)
    return dataclasses.replace(t, gyr=t.gyr[k], acc=t.acc[k], mag=t.mag[k],
                               opt_quat=t.opt_quat[k], movement=t.movement[k])


def _still_error_deg(q: np.ndarray, trial: broad.Trial) -> float:
    e = broad.error_angles(q[1000:], trial.opt_quat[1000:])["total"]
    return float(np.degrees(np.nanmedian(e)))


@needs_broad
@pytest.mark.parametrize("name", list(peers.PEERS))
def test_peer_outputs_are_enu_on_a_still_segment(name: str, still_start: broad.Trial) -> None:
    t = still_start
    q = peers.PEERS[name](t.gyr, t.acc, t.mag, t.rate_hz)
    assert q.shape == t.opt_quat.shape
    assert _still_error_deg(q, t) < 2.0


@needs_broad
@pytest.mark.parametrize("name", ["imufusion", "madgwick"])
def test_nwu_peers_need_the_rotation(name: str, still_start: broad.Trial) -> None:
    """Without Rz(90°) imufusion and ahrs-Madgwick are 90° off in heading: they are NWU."""
    t = still_start
    q_enu = peers.PEERS[name](t.gyr, t.acc, t.mag, t.rate_hz)
    q_raw = quat_multiply(quat_conjugate(peers.Q_NWU_TO_ENU), q_enu)
    assert _still_error_deg(q_raw, t) == pytest.approx(90.0, abs=3.0)


@needs_broad
def test_imufusion_convention_quirk(still_start: broad.Trial) -> None:
    """imufusion 1.3.3 ignores ``AhrsSettings(convention=...)``; assigning the attribute
    works, and its ENU output agrees with our NWU → ENU conversion."""
    import imufusion

    assert imufusion.AhrsSettings(convention=imufusion.CONVENTION_ENU).convention == \
        imufusion.CONVENTION_NWU
    t = still_start
    settings = imufusion.AhrsSettings(sample_rate=t.rate_hz)
    settings.convention = imufusion.CONVENTION_ENU
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(settings)
    ahrs.set_sample_period(1.0 / t.rate_hz)
    q = np.empty((t.gyr.shape[0], 4))
    for i in range(q.shape[0]):
        ahrs.update(np.degrees(t.gyr[i]), t.acc[i] / 9.80665, t.mag[i])
        q[i] = ahrs.get_quaternion()
    ours = peers.imufusion_ahrs(t.gyr, t.acc, t.mag, t.rate_hz)
    # Both start from the identity (a different orientation in each frame): compare after
    # Fusion's 3 s start-up has converged them.
    assert np.degrees(broad.error_angles(q[1500:], ours[1500:])["total"]).max() < 0.1


# ---------------------------------------------------------------------------- bench smoke

@needs_broad
def test_accuracy_main_one_trial(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv = tmp_path / "per_trial.csv"
    assert accuracy.main(["--trials", "1,2", "--peers", "vqf,vqf_6d",
                          "--per-trial", str(csv)]) == 0
    out = capsys.readouterr().out
    assert "VQF 9D" in out and "tune = odd trial numbers" in out
    rows = [r.split(",") for r in csv.read_text().splitlines()[1:]]
    vqf1 = next(r for r in rows if r[0] == "vqf" and r[1] == "1")
    assert float(vqf1[6]) == pytest.approx(1.986, abs=0.01)  # pins the harness on trial 01
    if filter_available():
        assert any(r[0] == "ours_9d" for r in rows) and any(r[0] == "ours_6d" for r in rows)


@needs_broad
def test_accuracy_summary_groups() -> None:
    infos = broad.list_trials(BROAD)
    assert len(infos) == 30
    assert [i.number for i in infos if i.magnetic] == list(range(28, 37))
    assert [i.number for i in infos if i.disturbed] == list(range(24, 37))
    assert sum(i.undisturbed for i in infos) == 17
    fake = {i.number: {"total": float(i.number), "heading": 0.0, "inclination": 0.0}
            for i in infos}
    s = accuracy.summarize(fake, infos)
    assert s["magnetic"] == pytest.approx(32.0)
    assert s["tuning"] == pytest.approx(np.mean([i.number for i in infos if i.number % 2]))


@needs_broad
@needs_filter
def test_tune_main_one_trial(capsys: pytest.CaptureFixture[str]) -> None:
    import fusion

    field = next(f for f in dataclasses.fields(fusion.FilterSettings)
                 if isinstance(getattr(fusion.FilterSettings(), f.name), float)
                 and not isinstance(getattr(fusion.FilterSettings(), f.name), bool))
    base = getattr(fusion.FilterSettings(), field.name)
    assert tune.main(["--trials", "1", "--processes", "1",
                      "--grid", f"{field.name}={base},{base * 0.5}"]) == 0
    assert "best on the tuning half" in capsys.readouterr().out
    assert tune.main(["--trials", "2"]) == 2  # held-out trials are refused


def test_throughput_main_short(capsys: pytest.CaptureFixture[str]) -> None:
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    try:
        assert throughput.main(["--seconds", "10", "--repeat", "1", "--slice", "200"]) == 0
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)
    out = capsys.readouterr().out
    assert "VQF.updateBatch" in out and "imufusion" in out and "Madgwick" in out
    assert "cold cache" in out and "warm cache" in out


def test_throughput_signals_are_consistent() -> None:
    m = throughput.synthetic_module(8.0, seed=3)
    still = m.time_s < 4.5
    up = rotate(m.quat[still], m.acc[still]).mean(axis=0)
    np.testing.assert_allclose(up, [0.0, 0.0, 9.80665], atol=0.05)
    field = rotate(m.quat, m.mag).mean(axis=0)
    np.testing.assert_allclose(field, throughput.EARTH_FIELD_UT, atol=0.1)
    # the gyro integrates to the truth (bias ≈ 0.01 rad/s over 1 s → < 2°)
    q = m.quat[1000].copy()
    for k in range(1001, 1201):
        q = quat_multiply(q, quat_from_rotvec(m.gyr[k] / throughput.RATE_HZ))
    e = broad.error_angles(q[None], m.quat[1200][None])["total"][0]
    assert np.degrees(e) < 2.0


def test_synthetic_main_one_seed(capsys: pytest.CaptureFixture[str]) -> None:
    assert synthetic.main(["--seeds", "0", "--profiles", "clean"]) == 0
    out = capsys.readouterr().out
    assert "profile 'clean'" in out and "VQF geod" in out and "ours flex" in out
    assert all(seg in out for seg in ("pelvis", "left_foot", "right_ankle"))
    assert "targets (clean" in out and "met on the seed mean" in out
    assert synthetic.main(["--profiles", "nope"]) == 2


@needs_xsens
def test_xsens_agreement_main(capsys: pytest.CaptureFixture[str]) -> None:
    assert xsens_agreement.main(["--limit", "1"]) == 0
    out = capsys.readouterr().out
    assert "VQF 9D" in out and "00B421AF" in out
    rows = xsens_agreement.agreement_rows(xsens_agreement.trial_files()[:1], None)
    vqf = next(r for r in rows if r["filter"] == "VQF 9D")
    assert vqf["geodesic_rmse"] < 5.0  # the legacy export's NWU frame was converted
    by_name = {r["filter"]: r for r in rows}
    assert {"ours 9D ext., no rejection", "VQF 9D, no rejection"} <= set(by_name)
    # 21AF's field never leaves the tolerance: the rejection must change nothing there
    ext = by_name["ours 9D extended"]
    assert ext["rejected_share"] == 0.0
    assert ext["geodesic_rmse"] == by_name["ours 9D ext., no rejection"]["geodesic_rmse"]


def test_decoder_main_short(capsys: pytest.CaptureFixture[str]) -> None:
    from bench import decoder

    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    # the pty latency section (real time, seconds per mode) is not part of this smoke run
    assert decoder.main(["--frames", "60", "--repeat", "1", "--latency-frames", "0"]) == 0
    if affinity is not None:
        assert os.sched_getaffinity(0) == affinity  # the pin is undone
    out = capsys.readouterr().out
    assert "7-module AT   clean" in out and "1-module API2 1% garbage" in out and "kept" in out
    assert "link max" in out and "56.7" in out and "281.0" in out
    rows = [line for line in out.splitlines() if line[1:9] == "-module "]
    lost = [int(line[34:].split()[1]) for line in rows]  # after the 34-character label
    assert len(lost) == 9 and not any(lost)  # every frame decoded in every scenario
    assert decoder.link_max_frame_rate(203, "api2") == pytest.approx(11520 / 233.6, rel=1e-3)


def test_live_main(capsys: pytest.CaptureFixture[str]) -> None:
    from bench import live

    assert live.main(["--repeat", "1"]) == 0
    out = capsys.readouterr().out
    assert "LiveFusion, one frame per push" in out and "real time" in out


def test_server_main_quick(capsys: pytest.CaptureFixture[str]) -> None:
    from bench import server

    assert server.main(["--quick", "--requests", "2"]) == 0
    out = capsys.readouterr().out
    assert "upload → analysed, binary capture" in out and "upload → analysed, CSV" in out
    assert "10 clients + uploads: median" in out and "p99" in out
    assert "20 requests (10 × 2)" in out


def test_viewer_bench_quick(capsys: pytest.CaptureFixture[str]) -> None:
    from bench import viewer

    assert viewer.main(["--seconds", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "per extra viewer: gaitdash" in out and "bare viser" in out


def test_knee_disturbance_main_with_the_live_view(capsys: pytest.CaptureFixture[str]) -> None:
    assert knee_disturbance.main(["--seeds", "0", "--profiles", "clean", "--strengths", "12",
                                  "--live"]) == 0
    out = capsys.readouterr().out
    assert "hinge 9ax" in out and "live hinge" in out and "live 9-axis" in out
    live = [ln for ln in out.splitlines() if ln.startswith("clean") and " 0   12" in ln]
    assert len(live) == 2  # the batch row and the live row of seed 0
    rot_live_nine, rot_live_hinge = (float(x) for x in live[1].split()[5::3])
    assert rot_live_hinge < rot_live_nine  # the live hinge knee holds the turned field
    assert knee_disturbance.main(["--profiles", "nope"]) == 2


@needs_neura
def test_neura_walk_main(capsys: pytest.CaptureFixture[str]) -> None:
    assert neura_walk.main(["--conventions"]) == 0
    out = capsys.readouterr().out
    assert "joint angles vs Vicon" in out and "*no magnetometer" in out
    assert "Xsens filter" in out and "X-Y-Z Cardan" in out and "importer:" in out
    assert neura_walk.main(["--json"]) == 0  # the analysis is cached: no second run
    doc = json.loads(capsys.readouterr().out)
    assert doc["walk_s"] == [10.5, 20.5] and set(doc["knees"]) == {"left_knee", "right_knee"}
    right = doc["joints"]["right_knee"]["flexion"]
    assert right["truth"] == "Vicon" and right["kept_share"] == 1.0
    assert right["methods"]["9-axis"]["rmse_deg"] < 6.0  # pins the harness (main: 3.1°)


def test_neura_walk_main_without_the_data(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("GAITDASH_SHARED", str(tmp_path))
    assert neura_walk.main([]) == 2
    assert "neura-walk not found" in capsys.readouterr().err
