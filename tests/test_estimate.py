"""The public entry point and the whole analysis on the synthetic gait laboratory: the
accuracy targets of the "Fusion core" issue, rate independence, and what each part buys."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from fusion import (
    CalibrationRecord,
    FilterSettings,
    FusionParams,
    analyse_recording,
    estimate_module,
    estimate_orientation,
    synthetic,
)
from fusion.chain import mean_quaternion
from fusion.conventions import SEGMENTS
from fusion.rotations import geodesic_angle

TARGET_PELVIS_DEG = 0.7
TARGET_SEGMENT_DEG = 1.0
TARGET_JOINT_DEG = 1.5


@cache
def session(seed: int = 0, profile: str = "clean") -> synthetic.SyntheticWalk:
    return synthetic.walk(seed=seed, profile=profile)


@cache
def calibrations(seed: int = 0, profile: str = "clean") -> dict[str, CalibrationRecord]:
    return synthetic.suit_calibrations(seed, profile)


def rmse_deg(q: np.ndarray, truth: np.ndarray) -> float:
    e = np.degrees(geodesic_angle(q, truth))
    return float(np.sqrt(np.nanmean(e**2)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clean_profile_meets_the_accuracy_targets(seed: int) -> None:
    walk = session(seed)
    result = analyse_recording(walk.recording, calibrations=calibrations(seed),
                               strides=walk.stride_ranges())
    for seg in SEGMENTS:
        limit = TARGET_PELVIS_DEG if seg == "pelvis" else TARGET_SEGMENT_DEG
        assert rmse_deg(result.sensor_quat[seg], walk.truth.sensor_quat[seg]) <= limit, seg
    for joint, ang in result.joint_angles_deg.items():
        err = np.sqrt(np.mean((ang - walk.truth.joint_angles_deg[joint]) ** 2, axis=0))
        assert np.all(err <= TARGET_JOINT_DEG), (joint, err)
    assert len(result.joint_angles_deg) == 6
    # the paper's check for drift: the final still posture within 1° of the initial one
    t = walk.time_s
    first = t < walk.events.still_end_s - 0.5
    last = t > walk.events.walk_end_s + 0.5
    for seg in SEGMENTS:
        q = result.segment_quat[seg]
        assert np.degrees(geodesic_angle(mean_quaternion(q[first]),
                                         mean_quaternion(q[last]))) < 1.0, seg


def test_agreement_with_the_dmp_is_reported_per_segment_axis_and_joint() -> None:
    walk = session()
    result = analyse_recording(walk.recording, calibrations=calibrations(),
                               strides=walk.stride_ranges())
    assert result.agreement_frame == "segment panels"
    for seg in SEGMENTS:
        agr = result.reference_agreement[seg]
        assert agr.heading_offset_deg is not None  # the DMP is 6-axis: aligned once
        for axis in ("x_roll", "y_pitch", "z_yaw"):
            s = agr.per_axis[axis]
            assert s.n_eff == len(walk.stride_ranges())  # strides are the units
            assert s.loa_low <= s.bias <= s.loa_high
            assert s.rmse < 2.0
    assert set(result.joint_agreement) == {"left_hip", "left_knee", "left_ankle",
                                           "right_hip", "right_knee", "right_ankle"}


def test_same_motion_at_100_200_and_285_hz_gives_the_same_orientation() -> None:
    """Gains are rate-independent: per-sample weights would change the filter's dynamics
    (shown below by scaling them as a per-sample implementation would)."""
    results = {}
    for rate in (100.0, 200.0, 2000.0 / 7.0):
        walk = synthetic.walk(seed=4, profile="ideal", rate_hz=rate)
        sig = walk.recording.modules["right_shank"]
        est = estimate_module(sig, FilterSettings())
        # compare on a common time grid: the truth is the same continuous motion
        results[rate] = (walk.time_s, est.quat, walk.truth.sensor_quat["right_shank"])
    errors = {r: np.degrees(geodesic_angle(q, truth)) for r, (_, q, truth) in results.items()}
    t100, q100, _ = results[100.0]
    t200, q200, _ = results[200.0]
    common = np.isin(np.round(t200, 9), np.round(t100, 9))
    diff = np.degrees(geodesic_angle(q200[common], q100[np.isin(np.round(t100, 9),
                                                                 np.round(t200, 9))]))
    assert diff.max() < 0.15
    for r, e in errors.items():
        assert np.sqrt(np.mean(e**2)) < 0.4, r
    # A per-sample implementation (weights fixed at their 200 Hz values) run at 100 Hz acts
    # as half the gain and twice the time constant: that moves the result far more.
    walk = synthetic.walk(seed=4, profile="ideal", rate_hz=100.0)
    sig = walk.recording.modules["right_shank"]
    d = FilterSettings()
    per_sample = estimate_module(sig, replace(d, kp_per_s=d.kp_per_s / 2.0,
                                              acc_time_constant_s=d.acc_time_constant_s * 2.0))
    moved = np.degrees(geodesic_angle(per_sample.quat, q100))
    assert moved.max() > 3 * diff.max()


def test_gyro_offset_from_the_initial_still_period_matters() -> None:
    walk = session()
    sig = walk.recording.modules["left_thigh"]
    truth = walk.truth.sensor_quat["left_thigh"]
    no_correction = FilterSettings(kp_per_s=0.0, ki_per_s2=0.0)  # isolate Eq. 1
    cal = calibrations()[sig.module]
    auto = estimate_module(sig, FusionParams(settings=no_correction, calibration=cal))
    none = estimate_module(sig, FusionParams(settings=no_correction, calibration=cal,
                                             gyro_offset_rad_s=None))
    np.testing.assert_allclose(auto.gyro_offset_rad_s, walk.truth.gyro_bias_rad_s["left_thigh"],
                               atol=np.radians(0.05))
    assert rmse_deg(auto.quat, truth) < 0.25 * rmse_deg(none.quat, truth)


def test_magnetometer_calibration_matters_for_heading() -> None:
    walk = session()
    rec = walk.recording
    plain = analyse_recording(rec)
    calibrated = analyse_recording(rec, calibrations=calibrations())
    worse = [rmse_deg(plain.sensor_quat[s], walk.truth.sensor_quat[s]) for s in SEGMENTS]
    better = [rmse_deg(calibrated.sensor_quat[s], walk.truth.sensor_quat[s]) for s in SEGMENTS]
    assert max(better) < 1.0 < max(worse)


def test_estimate_orientation_arrays_rate_and_timestamps() -> None:
    sig = session().recording.modules["pelvis"]
    by_rate = estimate_orientation(sig.gyr_rad_s, sig.acc_m_s2, sig.mag, 200.0)
    by_time = estimate_orientation(sig.gyr_rad_s, sig.acc_m_s2, sig.mag, None,
                                   timestamps=sig.time_s)
    assert by_rate.shape == (sig.n_samples, 4)
    np.testing.assert_allclose(by_rate, by_time, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(by_rate, axis=1), 1.0, atol=1e-12)
    six_axis = estimate_orientation(sig.gyr_rad_s, sig.acc_m_s2, None, 200.0)
    assert np.all(np.isfinite(six_axis))
    with pytest.raises(ValueError, match="rate_hz"):
        estimate_orientation(sig.gyr_rad_s, sig.acc_m_s2, None, None)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        estimate_orientation(sig.gyr_rad_s[:, :2], sig.acc_m_s2, None, 200.0)
    with pytest.raises(ValueError, match="increasing"):
        estimate_orientation(sig.gyr_rad_s, sig.acc_m_s2, None, None,
                             timestamps=sig.time_s[::-1])


def test_orientation_increments_give_the_same_result_as_rates() -> None:
    """Strapdown increments (the live stream's form) integrate exactly; point-sampled rates
    by the trapezoid rule. Both agree with the truth; with corrections on, with each other."""
    rates = synthetic.walk(seed=0, profile="ideal")
    incs = synthetic.walk(seed=0, profile="ideal", gyro_output="increment")
    seg = "left_foot"
    truth = rates.truth.sensor_quat[seg]
    gyro_only = FilterSettings(kp_per_s=0.0, ki_per_s2=0.0)
    assert rmse_deg(estimate_module(incs.recording.modules[seg], gyro_only).quat, truth) < 0.01
    assert rmse_deg(estimate_module(rates.recording.modules[seg], gyro_only).quat, truth) < 0.02
    a = estimate_module(rates.recording.modules[seg]).quat
    b = estimate_module(incs.recording.modules[seg]).quat
    assert abs(rmse_deg(a, truth) - rmse_deg(b, truth)) < 0.05


def test_dropped_frames_are_flagged_and_bridged() -> None:
    walk = synthetic.walk(seed=0, profile="ideal", gyro_output="increment")
    sig = walk.recording.modules["right_shank"]
    keep = np.ones(sig.n_samples, bool)
    keep[1000:1003] = False  # three frames lost mid-swing
    keep[1500] = False
    idx = np.flatnonzero(keep)
    dropped = sig.slice(0, sig.n_samples)
    dropped = replace(dropped, time_s=sig.time_s[idx], gyr_increment_rad=sig.gyr_increment_rad[idx],
                      acc_m_s2=sig.acc_m_s2[idx], mag=sig.mag[idx], ref_quat=sig.ref_quat[idx],
                      gyr_valid=None, acc_valid=None, mag_valid=None, ref_valid=None)
    rec = replace(walk.recording, modules={**walk.recording.modules, "right_shank": dropped})
    est = estimate_module(dropped)
    assert est.diagnostics.gyro_bridged_samples == 2
    full = estimate_module(sig)
    assert rmse_deg(est.quat, full.quat[idx]) < 0.5
    result = analyse_recording(replace(rec, modules={"right_shank": dropped}))
    assert result.quality["right_shank"].dropped_frames == 4
    assert result.quality["right_shank"].gyro_bridged_samples == 2
    assert any("pelvis" in note for note in result.notes)  # no chain without the pelvis


def test_paper_hardware_profile_runs_and_flags_its_limits() -> None:
    walk = session(0, "paper_hardware")
    result = analyse_recording(walk.recording, calibrations=calibrations(0, "paper_hardware"))
    q = result.quality
    assert q["right_shank"].gyro_invalid_share > 0.02  # ±250 °/s saturates in swing
    assert q["pelvis"].gyro_invalid_share == 0.0
    assert q["pelvis"].mag_stale_or_invalid_share == pytest.approx(1 - 75 / 200, abs=0.02)
    assert all(np.all(np.isfinite(v)) for v in result.sensor_quat.values())
    assert rmse_deg(result.sensor_quat["pelvis"], walk.truth.sensor_quat["pelvis"]) < 2.0


def test_a_calibration_that_no_longer_fits_the_field_is_reported() -> None:
    walk = session()
    good = analyse_recording(walk.recording, calibrations=calibrations())
    assert not [n for n in good.notes if "field" in n]
    rec = walk.recording
    pelvis = rec.modules["pelvis"]
    assert pelvis.mag is not None
    stronger = replace(pelvis, mag=pelvis.mag * 1.3)  # a steel bed frame next to the patient
    moved = replace(rec, modules={**rec.modules, "pelvis": stronger})
    bad = analyse_recording(moved, calibrations=calibrations())
    assert any("M1" in n and "field norm" in n for n in bad.notes)


def test_a_reference_with_two_valid_samples_leaves_its_agreement_out_not_the_analysis() -> None:
    """A module whose reference quaternions are all invalid but two (a CSV with a broken
    reference column): the analysis once raised "need at least 3 valid pairs" and the session
    failed; now that agreement is left out, its note says why, and the rest stands."""
    from dataclasses import replace

    walk = session()
    rec = walk.recording
    shank = rec.modules["left_shank"]
    assert shank.ref_quat is not None
    broken = np.full_like(shank.ref_quat, np.nan)
    broken[:2] = shank.ref_quat[:2]
    rec = replace(rec, modules={**rec.modules,
                                "left_shank": replace(shank, ref_quat=broken)})
    result = analyse_recording(rec, calibrations=calibrations(), strides=walk.stride_ranges())
    assert "left_shank" not in result.reference_agreement
    assert "right_shank" in result.reference_agreement
    assert any("no agreement with the reference" in n and "valid" in n for n in result.notes), \
        result.notes
    assert "left_knee" in result.joint_angles_deg
