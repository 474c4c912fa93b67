"""The synthetic gait laboratory: determinism, physics consistency, conventions, profiles."""

from __future__ import annotations

import time
from dataclasses import fields
from itertools import pairwise
from typing import TypeVar

import numpy as np
import pytest

from fusion.conventions import (
    FLEXION_SIGN,
    GRAVITY_M_S2,
    JOINTS,
    MODULE_SEGMENTS,
    SEGMENT_MODULES,
    SEGMENTS,
    SIDE_SIGN,
)
from fusion.rotations import (
    euler_zxy_from_dcm,
    geodesic_angle,
    quat_about_z,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_to_dcm,
    relative_orientation,
    rotate,
)
from fusion.synthetic import (
    BodyDims,
    SyntheticFigureEight,
    SyntheticWalk,
    figure_eight,
    joint_curves,
    joint_quat,
    nominal_mount,
    walk,
    walk_with_turn_and_pause,
)
from fusion.synthetic.hardware import MAG_OVERFLOW, lowpass2
from fusion.synthetic.sensors import PROFILES, draw_hardware, measure_mag

G = GRAVITY_M_S2
UP = np.array([0.0, 0.0, 1.0])
A = TypeVar("A")


def _r(x: A | None) -> A:
    """A channel that must be present."""
    assert x is not None
    return x


@pytest.fixture(scope="module")
def ideal() -> SyntheticWalk:
    return walk(seed=3, profile="ideal")


@pytest.fixture(scope="module")
def clean() -> SyntheticWalk:
    return walk(seed=3, profile="clean")


@pytest.fixture(scope="module")
def paper() -> SyntheticWalk:
    return walk(seed=3, profile="paper_hardware")


def _arrays(session: SyntheticWalk) -> list[np.ndarray]:
    """Every array of a session, in a fixed order."""
    out: list[np.ndarray] = []
    for seg in sorted(session.recording.modules):
        sig = session.recording.modules[seg]
        for f in fields(sig):
            v = getattr(sig, f.name)
            if isinstance(v, np.ndarray):
                out.append(v)
        for kind in sorted(session.raw_counts.get(seg, {})):
            out.append(session.raw_counts[seg][kind])
    tr = session.truth
    for name in ("sensor_quat", "segment_quat", "joint_angles_deg", "gyr_rad_s", "acc_m_s2",
                 "gyro_bias_rad_s", "hard_iron_ut", "soft_iron"):
        d = getattr(tr, name)
        out.extend(np.asarray(d[k]) for k in sorted(d))
    return out


# --- determinism ------------------------------------------------------------------------


def test_same_seed_is_bit_identical_and_other_seed_differs() -> None:
    a = walk(seed=11, profile="paper_hardware")
    b = walk(seed=11, profile="paper_hardware")
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
    c = walk(seed=12, profile="paper_hardware")
    assert a.truth.heading_deg != c.truth.heading_deg
    assert not np.array_equal(_r(a.recording.modules["pelvis"].gyr_rad_s)[:100],
                              _r(c.recording.modules["pelvis"].gyr_rad_s)[:100])
    assert not np.array_equal(a.truth.hard_iron_ut["left_foot"],
                              c.truth.hard_iron_ut["left_foot"])


def test_hardware_depends_only_on_seed_and_module() -> None:
    h1, h2 = draw_hardware(5, "M3"), draw_hardware(5, "M3")
    assert np.array_equal(h1.soft_iron, h2.soft_iron)
    assert not np.array_equal(h1.hard_iron_ut, draw_hardware(5, "M4").hard_iron_ut)
    bias_dps = np.abs(np.rad2deg(h1.gyro_bias_rad_s))
    assert np.all((bias_dps >= 0.5) & (bias_dps <= 2.0))
    assert np.allclose(h1.soft_iron, h1.soft_iron.T)
    assert np.abs(h1.soft_iron - np.eye(3)).max() <= 0.05
    assert 5.0 <= np.linalg.norm(h1.hard_iron_ut) <= 30.0


# --- recording contract -----------------------------------------------------------------


def test_recording_layout_config_and_metadata(paper: SyntheticWalk) -> None:
    rec = paper.recording
    assert rec.segments == SEGMENTS
    assert rec.module_map() == MODULE_SEGMENTS
    cfg = rec.config
    assert (cfg.gyro_range_dps, cfg.accel_range_g, cfg.mag_range_gauss) == (250, 2, 1.3)
    assert (cfg.dlpf_hz, cfg.sample_rate_hz, cfg.mag_rate_hz) == (5.0, 200.0, 75.0)
    assert cfg.mag_unit == "µT" and cfg.reference_name == "DMP"
    assert not cfg.reference_has_magnetometer
    assert rec.source == "synthetic:walk:paper_hardware"
    assert rec.metadata["seed"] == 3 and rec.metadata["profile"] == "paper_hardware"
    assert walk(0, "clean").recording.config.dlpf_hz is None
    n = paper.time_s.size
    for seg, sig in rec.modules.items():
        assert sig.module == SEGMENT_MODULES[seg]
        assert np.array_equal(sig.time_s, paper.time_s)
        for arr in (_r(sig.gyr_rad_s), _r(sig.acc_m_s2), _r(sig.mag)):
            assert arr is not None and arr.shape == (n, 3)
        assert _r(sig.ref_quat).shape == (n, 4)
        assert set(paper.raw_counts[seg]) == {"gyro", "accel", "mag"}
        assert all(c.dtype == np.int16 for c in paper.raw_counts[seg].values())
    assert paper.time_s[-1] > 12.0 and np.allclose(np.diff(paper.time_s), 1 / 200)


def test_default_walk_is_fast() -> None:
    walk(seed=0)  # warm caches
    t0 = time.perf_counter()
    walk(seed=1, profile="clean")
    assert time.perf_counter() - t0 < 0.5


# --- conventions ------------------------------------------------------------------------


def test_initial_segment_frames_equal_body_frame(ideal: SyntheticWalk) -> None:
    tr = ideal.truth
    d = _r(tr.walking_direction)
    assert abs(d[2]) < 1e-15 and np.isclose(np.linalg.norm(d), 1.0)
    r_b = quat_to_dcm(_r(tr.body_quat))
    assert np.allclose(r_b[:, 0], d) and np.allclose(r_b[:, 1], UP)
    assert np.allclose(r_b[:, 2], np.cross(d, UP))
    for seg in SEGMENTS:
        assert geodesic_angle(tr.segment_quat[seg][0], _r(tr.body_quat)) < 1e-12
        assert np.allclose(quat_multiply(tr.segment_quat[seg], tr.mount_quat[seg]),
                           tr.sensor_quat[seg], atol=1e-12)
    # walking north: X = (0, 1, 0), Y = up, Z = east
    north = _r(walk(0, "ideal", heading_deg=0.0, n_steps=2).truth.body_quat)
    assert np.allclose(quat_to_dcm(north), [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_mountings_are_realistic(ideal: SyntheticWalk) -> None:
    tr = ideal.truth
    dims = BodyDims.from_height(1.75)
    x_pelvis = rotate(tr.sensor_quat["pelvis"][0], [1.0, 0.0, 0.0])
    assert np.rad2deg(np.arccos(x_pelvis @ _r(tr.walking_direction))) <= 3.0 + 1e-9
    for seg in SEGMENTS:
        mis = geodesic_angle(tr.mount_quat[seg], nominal_mount(seg, dims).quat)
        assert np.rad2deg(mis) <= (3.0 if seg == "pelvis" else 10.0) + 1e-9
    for seg in ("left_thigh", "right_shank"):
        r = quat_to_dcm(nominal_mount(seg, dims).quat)
        assert np.allclose(r[:, 0], [0, 1, 0]) and np.allclose(r[:, 2], [1, 0, 0])


def test_joint_angles_recovered_by_jcs_euler(ideal: SyntheticWalk) -> None:
    tr = ideal.truth
    for j in JOINTS:
        rel = quat_to_dcm(relative_orientation(tr.segment_quat[j.proximal],
                                               tr.segment_quat[j.distal]))
        abc = np.rad2deg(euler_zxy_from_dcm(rel))
        sign = np.array([FLEXION_SIGN[j.kind], SIDE_SIGN[j.side], SIDE_SIGN[j.side]])
        assert np.abs(abc * sign - tr.joint_angles_deg[j.name]).max() < 1e-9, j.name


def test_joint_quat_is_intrinsic_zxy() -> None:
    angles = np.array([[40.0, 10.0, -15.0]])
    for kind in ("hip", "knee", "ankle"):
        for side in ("left", "right"):
            abc = np.rad2deg(euler_zxy_from_dcm(quat_to_dcm(joint_quat(kind, side, angles))))
            sign = np.array([FLEXION_SIGN[kind], SIDE_SIGN[side], SIDE_SIGN[side]])
            assert np.allclose(abc[0] * sign, angles[0])
    # right hip flexion swings the knee (segment −Y end) forward (+X)
    knee_dir = rotate(joint_quat("hip", "right", [[30.0, 0.0, 0.0]])[0], [0.0, -1.0, 0.0])
    assert knee_dir[0] > 0.4


def test_gait_curves_are_normative(ideal: SyntheticWalk) -> None:
    ph = np.linspace(0.0, 1.0, 1001)
    knee = joint_curves("knee", ph)[:, 0]
    hip = joint_curves("hip", ph)[:, 0]
    ankle = joint_curves("ankle", ph)[:, 0]
    swing = ph >= 0.6
    assert 55.0 <= knee[swing].max() <= 70.0
    assert 35.0 <= np.ptp(hip) <= 50.0 and 25.0 <= hip.max() <= 40.0
    assert 20.0 <= np.ptp(ankle) <= 35.0
    assert np.argmin(ankle) > 550  # peak plantarflexion around toe off
    walking = ideal.events.phase_labels(ideal.time_s) == "walk"
    for side in ("left", "right"):
        ja = ideal.truth.joint_angles_deg
        assert 55.0 <= ja[f"{side}_knee"][walking, 0].max() <= 70.0
        assert 35.0 <= np.ptp(ja[f"{side}_hip"][walking, 0]) <= 50.0
        assert 15.0 <= np.ptp(ja[f"{side}_ankle"][walking, 0]) <= 40.0
        for j in ("hip", "knee", "ankle"):  # standing posture at both ends
            assert np.abs(ja[f"{side}_{j}"][~walking]).max() < 1e-9


# --- physics consistency (ideal profile) ------------------------------------------------


def test_ideal_gyro_integrates_to_true_orientation(ideal: SyntheticWalk) -> None:
    tr, dt = ideal.truth, 1.0 / 200.0
    q_true = np.stack([tr.sensor_quat[s] for s in SEGMENTS], axis=1)  # (N, 7, 4)
    omega = np.stack([_r(ideal.recording.modules[s].gyr_rad_s) for s in SEGMENTS], axis=1)
    steps = quat_from_rotvec(0.5 * (omega[1:] + omega[:-1]) * dt)
    q = q_true[0].copy()
    worst = 0.0
    for k in range(1, q_true.shape[0]):
        q = quat_multiply(q, steps[k - 1])
        if k % 50 == 0:
            worst = max(worst, float(geodesic_angle(q, q_true[k]).max()))
    assert np.rad2deg(worst) < 0.1


def test_orientation_increments_are_exact() -> None:
    s = walk(seed=3, profile="ideal", gyro_output="increment", n_steps=4)
    sig, q_true = s.recording.modules["right_foot"], s.truth.sensor_quat["right_foot"]
    assert sig.gyr_rad_s is None and sig.gyr_increment_rad is not None
    q = q_true[0]
    for k in range(1, q_true.shape[0]):
        q = quat_multiply(q, quat_from_rotvec(_r(sig.gyr_increment_rad)[k]))
    assert geodesic_angle(q, q_true[-1]) < 1e-9


def test_ideal_accelerometer_and_gyro_when_still(ideal: SyntheticWalk) -> None:
    still = ideal.events.phase_labels(ideal.time_s) == "still"
    for seg, sig in ideal.recording.modules.items():
        q = ideal.truth.sensor_quat[seg][still]
        expected = rotate(quat_conjugate(q), [0.0, 0.0, G])
        # finite-difference round-off on positions of a few metres: ~1e-6 m/s²
        assert np.abs(_r(sig.acc_m_s2)[still] - expected).max() < 1e-5
        assert np.abs(_r(sig.gyr_rad_s)[still]).max() < 1e-8


def test_ideal_accelerometer_sees_lever_arm_motion(ideal: SyntheticWalk) -> None:
    acc = ideal.truth.acc_m_s2["right_foot"]
    assert np.abs(np.linalg.norm(acc, axis=1) - G).max() > 10.0
    # linear acceleration integrates back to the site's displacement (double integration)
    tr = ideal.truth
    q, p = tr.sensor_quat["right_shank"], tr.site_position_m["right_shank"]
    a_enu = rotate(q, tr.acc_m_s2["right_shank"]) - [0.0, 0.0, G]
    dt = 1.0 / 200.0
    v = np.cumsum(0.5 * (a_enu[1:] + a_enu[:-1]), axis=0) * dt
    disp = np.sum(0.5 * (v[1:] + v[:-1]), axis=0) * dt
    assert np.allclose(disp, p[-1] - p[0], atol=0.02)


def test_clean_still_periods_are_still(clean: SyntheticWalk) -> None:
    labels = clean.events.phase_labels(clean.time_s)
    still = labels == "still"
    assert clean.events.still_end_s >= 2.0
    assert clean.time_s[-1] - clean.events.walk_end_s >= 2.0
    for seg, sig in clean.recording.modules.items():
        bias = clean.truth.gyro_bias_rad_s[seg]
        err = np.rad2deg(_r(sig.gyr_rad_s)[still].mean(axis=0) - bias)
        assert np.abs(err).max() < 0.02
        assert np.rad2deg(_r(sig.gyr_rad_s)[still].std(axis=0)).max() < 0.1
        assert np.abs(np.linalg.norm(_r(sig.acc_m_s2)[still], axis=1) - G).max() < 0.3
        assert np.isclose(np.linalg.norm(_r(sig.acc_m_s2)[still], axis=1).mean(), G, atol=0.01)


def test_magnetometer_model_inverts_to_earth_field(ideal: SyntheticWalk,
                                                   clean: SyntheticWalk) -> None:
    for session, tol in ((ideal, 1e-9), (clean, 1.5)):
        tr = session.truth
        for seg, sig in session.recording.modules.items():
            m = (_r(sig.mag) - tr.hard_iron_ut[seg]) @ np.linalg.inv(tr.soft_iron[seg]).T
            b_earth = rotate(tr.sensor_quat[seg], m)
            assert np.abs(b_earth - tr.earth_field_ut).max() < tol
    b = clean.truth.earth_field_ut
    assert np.isclose(np.linalg.norm(b), 48.0) and b[0] == 0.0 and b[1] > 0.0 > b[2]
    assert 50.0 <= np.rad2deg(np.arctan2(-b[2], b[1])) <= 60.0
    sig = clean.recording.modules["left_thigh"]
    raw_err = _r(sig.mag) - clean.truth.mag_ut["left_thigh"]
    assert np.abs(raw_err).max() > 3.0  # the iron is really there


def test_dmp_reference(ideal: SyntheticWalk, clean: SyntheticWalk) -> None:
    for seg in SEGMENTS:
        off = ideal.truth.ref_heading_offset_rad[seg]
        expected = quat_multiply(quat_about_z(off), ideal.truth.sensor_quat[seg])
        ref = _r(ideal.recording.modules[seg].ref_quat)
        assert geodesic_angle(ref, expected).max() < 1e-9
        # clean: tilt noise of a fraction of a degree and a slow yaw drift
        tr, ref = clean.truth, _r(clean.recording.modules[seg].ref_quat)
        drift = tr.ref_yaw_drift_rad_s[seg]
        assert 0.5 <= abs(np.rad2deg(drift) * 60.0) <= 1.0
        yaw = tr.ref_heading_offset_rad[seg] + drift * (clean.time_s - clean.time_s[0])
        err = np.rad2deg(geodesic_angle(ref, quat_multiply(quat_about_z(yaw),
                                                           tr.sensor_quat[seg])))
        assert 0.1 < err.mean() < 0.7 and err.max() < 2.0
    offsets = [clean.truth.ref_heading_offset_rad[s] for s in SEGMENTS]
    assert np.ptp(offsets) > 0.5  # arbitrary heading per module


# --- protocol ---------------------------------------------------------------------------


def test_ten_steps_right_foot_first(ideal: SyntheticWalk) -> None:
    ev = ideal.events
    hs_r, hs_l = ev.heel_strikes_s["right"], ev.heel_strikes_s["left"]
    assert hs_r.size == 5 and hs_l.size == 5
    strikes = sorted([(t, "right") for t in hs_r] + [(t, "left") for t in hs_l])
    assert [s for _, s in strikes] == ["right", "left"] * 5
    assert ev.still_end_s < strikes[0][0] and strikes[-1][0] < ev.alignment_s[0]
    assert ev.alignment_s[0] == pytest.approx(ev.walk_end_s)
    cadence = 60.0 / np.diff([t for t, _ in strikes]).mean()
    assert 105.0 <= cadence <= 110.0
    # the right foot starts moving first
    t = ideal.time_s

    def first_motion(seg: str) -> float:
        v = np.linalg.norm(np.gradient(ideal.truth.site_position_m[seg], t, axis=0), axis=1)
        return float(t[np.argmax(v > 0.1)])

    assert first_motion("right_foot") < first_motion("left_foot")
    # stance/swing labels: the right foot is in swing mid-way between toe off and heel strike
    to = ev.toe_offs_s["right"][1]
    nxt = hs_r[hs_r > to][0]
    assert not ev.stance("right", np.array([(to + nxt) / 2]))[0]
    assert ev.stance("left", np.array([(to + nxt) / 2]))[0]
    # strides: heel strike to heel strike of one foot, as sample ranges
    strides = ideal.stride_ranges()
    assert len(strides) == 4 and len(ideal.stride_ranges("left")) == 4
    for (a, b), (c, _) in pairwise(strides):
        assert b == c and 200 < b - a < 240  # ≈ 1.1 s at 200 Hz
    # the rear (right) foot ends level with the left one; the pelvis travelled 10 steps
    p = ideal.truth.site_position_m
    gap = p["right_foot"][-1] - p["left_foot"][-1]
    assert abs(gap @ _r(ideal.truth.walking_direction)) < 1e-6
    travel = (p["pelvis"][-1] - p["pelvis"][0]) @ _r(ideal.truth.walking_direction)
    step = 0.5 * 1.2 * 120.0 / ideal.recording.metadata["cadence_spm"]
    assert travel == pytest.approx(10 * step, rel=1e-9)


def test_same_motion_at_any_rate() -> None:
    runs = {r: walk(seed=4, profile="ideal", rate_hz=r, n_steps=4) for r in
            (100.0, 200.0, 285.714)}
    a, b, c = runs[100.0], runs[200.0], runs[285.714]
    for seg in SEGMENTS:
        assert np.array_equal(a.truth.sensor_quat[seg], b.truth.sensor_quat[seg][::2])
        assert np.array_equal(a.truth.gyr_rad_s[seg], b.truth.gyr_rad_s[seg][::2])
        # 285.714 Hz: interpolate (normalised lerp) onto the 100 Hz times
        tc, qc = c.time_s, c.truth.sensor_quat[seg]
        ta = a.time_s[a.time_s <= tc[-1]]
        k = np.clip(np.searchsorted(tc, ta) - 1, 0, tc.size - 2)
        w = ((ta - tc[k]) / (tc[k + 1] - tc[k]))[:, None]
        q1 = qc[k + 1] * np.sign(np.sum(qc[k] * qc[k + 1], axis=1, keepdims=True))
        qi = quat_normalize((1 - w) * qc[k] + w * q1)
        assert np.rad2deg(geodesic_angle(qi, a.truth.sensor_quat[seg][: ta.size]).max()) < 0.02
    assert a.truth.heading_deg == c.truth.heading_deg
    assert np.array_equal(a.truth.hard_iron_ut["pelvis"], c.truth.hard_iron_ut["pelvis"])


def test_walk_with_turn_and_pause() -> None:
    s = walk_with_turn_and_pause(seed=2, profile="clean", turn_deg=180.0)
    labels = s.events.phase_labels(s.time_s)
    assert [p[0] for p in s.events.phases] == ["still", "walk", "turn", "pause", "walk",
                                               "still"]
    assert (labels == "pause").sum() / 200.0 >= 2.0
    q = s.truth.segment_quat["pelvis"]
    fwd = quat_to_dcm(q[[0, -1]])[:, :, 0]
    assert np.allclose(fwd[0], -fwd[1], atol=1e-9)
    pause = labels == "pause"
    for seg, sig in s.recording.modules.items():
        err = _r(sig.gyr_rad_s)[pause] - s.truth.gyro_bias_rad_s[seg]
        assert np.rad2deg(np.abs(err).max()) < 0.3
    assert s.events.heel_strikes_s["right"].size == 6
    assert len(s.stride_ranges()) == 4  # 2 per bout: none spans the turn and pause
    assert s.events.alignment_s.size == 2
    p = s.truth.site_position_m["pelvis"]
    assert np.linalg.norm(p[-1, :2] - p[0, :2]) < 0.3  # walked back
    quarter = walk_with_turn_and_pause(seed=2, profile="ideal", turn_deg=90.0, steps_per_bout=2)
    f = quat_to_dcm(quarter.truth.segment_quat["pelvis"][[0, -1]])[:, :, 0]
    assert abs(f[0] @ f[1]) < 1e-9


# --- paper hardware ---------------------------------------------------------------------


def test_paper_hardware_saturation(paper: SyntheticWalk) -> None:
    mods = paper.recording.modules
    for seg in ("left_shank", "right_shank", "left_foot", "right_foot"):
        assert not _r(mods[seg].gyr_valid).all(), seg
        # the DLPF may overshoot a clipped peak a little; the int16 register caps it
        assert np.rad2deg(np.abs(_r(mods[seg].gyr_rad_s))).max() <= 32768 / 131.0
    for seg in ("left_foot", "right_foot"):
        assert not _r(mods[seg].acc_valid).all()
    for seg, sig in mods.items():
        assert np.abs(_r(sig.acc_m_s2)).max() <= 2.0 * G + 1e-9
        if seg == "pelvis" or seg.endswith("thigh"):
            assert _r(sig.gyr_valid).all() and _r(sig.acc_valid).all()
        # invalid samples only while walking, where the truth really exceeds the range
        walking = paper.events.phase_labels(paper.time_s) == "walk"
        assert not np.any(~_r(sig.gyr_valid) & ~walking)
    true_peak = np.rad2deg(np.abs(paper.truth.gyr_rad_s["right_shank"])).max()
    assert true_peak > 300.0


def test_paper_hardware_dlpf_lags_and_smooths(paper: SyntheticWalk, clean: SyntheticWalk) -> None:
    g = _r(paper.recording.modules["left_thigh"].gyr_rad_s)[:, 2]
    true = paper.truth.gyr_rad_s["left_thigh"][:, 2]
    lags = np.arange(0, 30)
    cc = [np.dot(g[lag:], true[: true.size - lag]) for lag in lags]
    assert 5 <= lags[int(np.argmax(cc))] <= 12  # 2nd-order 5 Hz Butterworth: ≈ 45 ms
    still = paper.events.phase_labels(paper.time_s) == "still"
    noise_paper = _r(paper.recording.modules["pelvis"].gyr_rad_s)[still].std(axis=0)
    noise_clean = _r(clean.recording.modules["pelvis"].gyr_rad_s)[still].std(axis=0)
    assert np.all(noise_paper < noise_clean)
    x = np.ones((500, 1)) * 3.0
    assert np.allclose(lowpass2(x, 1000.0, 5.0), 3.0)  # unit DC gain, steady-state start


def test_magnetometer_stale_share(paper: SyntheticWalk) -> None:
    for seg, sig in paper.recording.modules.items():
        stale = 1.0 - _r(sig.mag_valid).mean()
        assert stale == pytest.approx(1.0 - 75.0 / 200.0, abs=0.01)
        fresh = np.flatnonzero(_r(sig.mag_valid))
        held = np.setdiff1d(np.arange(1, sig.n_samples), fresh)
        assert np.array_equal(_r(sig.mag)[held], _r(sig.mag)[held - 1], equal_nan=True)
        assert paper.raw_counts[seg]["mag"].shape == _r(sig.mag).shape


def test_counts_round_trip_within_one_lsb(paper: SyntheticWalk) -> None:
    for seg, sig in paper.recording.modules.items():
        c = paper.raw_counts[seg]
        assert np.abs(np.rad2deg(_r(sig.gyr_rad_s)) * 131.0 - c["gyro"]).max() <= 1.0
        assert np.abs(_r(sig.acc_m_s2) / G * 16384.0 - c["accel"]).max() <= 1.0
        ok = c["mag"] != MAG_OVERFLOW
        assert np.abs(_r(sig.mag)[ok] / 100.0 * 1090.0 - c["mag"][ok]).max() <= 1.0
        assert np.all(np.isnan(_r(sig.mag)[~ok]))
        assert c["mag"].min() >= -2048 or np.any(c["mag"] == MAG_OVERFLOW)


def test_magnetometer_overflow_is_invalid() -> None:
    prof, hw = PROFILES["paper_hardware"], draw_hardware(0, "M1")
    field = np.array([[30.0, 0.0, 0.0], [0.0, 0.0, -400.0]])
    out = measure_mag(field, np.arange(2), np.ones(2, dtype=bool), hw.applied(prof), prof,
                      np.random.default_rng(0))
    assert out.counts is not None
    assert out.mag_valid.tolist() == [True, False]
    assert out.counts[1, 2] == MAG_OVERFLOW and np.isnan(out.mag_ut[1, 2])


# --- figure eight -----------------------------------------------------------------------


def test_figure_eight_covers_sphere_with_walk_hardware() -> None:
    f = figure_eight(seed=3, module="M4", profile="clean")
    assert isinstance(f, SyntheticFigureEight) and f.module == "M4"
    assert f.recording.segments == ("left_foot",)
    w = walk(seed=3, profile="clean", n_steps=2)
    for name in ("hard_iron_ut", "soft_iron", "gyro_bias_rad_s"):
        assert np.array_equal(getattr(f.truth, name)["left_foot"],
                              getattr(w.truth, name)["left_foot"])
    tr = f.truth
    b = tr.mag_ut["left_foot"]
    octant = (b > 0) @ np.array([1, 2, 4])
    assert np.all(np.bincount(octant, minlength=8) > 0.02 * octant.size)
    rate = np.rad2deg(np.linalg.norm(tr.gyr_rad_s["left_foot"], axis=1))
    assert rate.max() < 250.0
    t = f.time_s
    ends = (t < 2.0) | (t > t[-1] - 2.0)
    assert rate[ends].max() < 1e-6 and f.events.still_end_s >= 2.0
    sig = f.recording.modules["left_foot"]
    m = (_r(sig.mag) - tr.hard_iron_ut["left_foot"]) @ np.linalg.inv(tr.soft_iron["left_foot"]).T
    assert np.abs(rotate(tr.sensor_quat["left_foot"], m) - tr.earth_field_ut).max() < 1.5
    pelvis = figure_eight(seed=3, module="M1", profile="paper_hardware").recording.modules
    assert _r(pelvis["pelvis"].gyr_valid).all()  # a calibration sweep never saturates
