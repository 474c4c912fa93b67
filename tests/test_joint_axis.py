"""Heading from the body, not the room (issue 7, item 4): the synthetic shank disturbance and
the magnetometer-free knee flexion of :mod:`fusion.joint_axis` (Seel et al., Sensors 2014)."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from fusion import Analysis, FilterSettings, analyse_recording
from fusion.chain import joint_angles, segment_orientations
from fusion.conventions import JOINTS
from fusion.hinge_heading import (
    HingeHeadingTracker,
    apply_heading_offset,
    constraint_knee_angles,
    hinge_heading_offset,
)
from fusion.joint_axis import (
    HingeAxes,
    HingeFlexionTracker,
    constraint_knee_flexion,
    hinge_flexion,
    identify_hinge_axes,
)
from fusion.rotations import quat_conjugate, quat_from_rotvec, quat_multiply, rotate
from fusion.synthetic import MagDisturbance, SyntheticWalk, suit_calibrations, walk

SIDES = ("left", "right")
EXTENDED = FilterSettings.extended()


@cache
def session(seed: int, profile: str = "clean", disturbed: bool = False) -> SyntheticWalk:
    return walk(seed, profile, mag_disturbance=MagDisturbance() if disturbed else None)


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(u @ v), -1.0, 1.0))))


def calibrated_field(w: SyntheticWalk, seg: str) -> np.ndarray:
    """The recorded field with the true iron removed, in earth axes (true orientation)."""
    tr = w.truth
    m = w.recording.modules[seg].mag
    assert m is not None
    b = np.linalg.solve(tr.soft_iron[seg], (m - tr.hard_iron_ut[seg]).T).T
    return rotate(tr.sensor_quat[seg], b)


def true_rate_axes(w: SyntheticWalk, side: str) -> HingeAxes:
    """The lab's true hinge axes: the same identification on the true (noise- and bias-free)
    angular rates. The lab's knee also rotates (±5°) and ab/adducts (±2.5°) with flexion, so
    its best-fitting hinge is not the thigh's ISB Z: ≈ 11° from it in the thigh, ≈ 7° in the
    shank, for every seed (the tilt is anatomical, the mounting misalignments move both)."""
    tr = w.truth
    return identify_hinge_axes(tr.gyr_rad_s[f"{side}_thigh"], tr.gyr_rad_s[f"{side}_shank"])


# --- A: the synthetic magnetic disturbance -----------------------------------------------


def test_disturbance_changes_one_magnetometer_during_its_interval_only() -> None:
    plain, dist = session(3), session(3, disturbed=True)
    d = dist.mag_disturbance
    assert d is not None and d.module == "M6" and d.field_ut is not None
    assert d.start_s == dist.events.still_end_s and d.end_s == dist.events.walk_end_s
    assert dist.recording.metadata["mag_disturbance"] == d.to_dict()
    t = dist.time_s
    inside = (t > d.start_s) & (t < d.end_s)
    for seg, sig in dist.recording.modules.items():
        other = plain.recording.modules[seg]
        assert np.array_equal(sig.gyr_rad_s, other.gyr_rad_s)  # motion untouched
        assert np.array_equal(dist.truth.mag_ut[seg], plain.truth.mag_ut[seg])  # truth too
        if seg != "right_shank":
            assert np.array_equal(sig.mag, other.mag), seg
    m_d = dist.recording.modules["right_shank"].mag
    m_p = plain.recording.modules["right_shank"].mag
    assert m_d is not None and m_p is not None
    assert np.array_equal(m_d[~inside], m_p[~inside])  # bit-identical outside the interval
    # the calibrated field's norm and dip deviate inside the interval, and only there
    earth = dist.truth.earth_field_ut
    b = calibrated_field(dist, "right_shank")
    norm_dev = np.abs(np.linalg.norm(b, axis=1) - np.linalg.norm(earth))
    dip = np.degrees(np.arcsin(-b[:, 2] / np.linalg.norm(b, axis=1)))
    dip_dev = np.abs(dip - np.degrees(np.arcsin(-earth[2] / np.linalg.norm(earth))))
    heading_dev = np.degrees(np.abs(np.angle(np.exp(1j * (np.arctan2(b[:, 0], b[:, 1])
                                                            - np.arctan2(earth[0], earth[1]))))))
    full = (t > d.start_s + d.ramp_s) & (t < d.end_s - d.ramp_s)
    assert norm_dev[~inside].max() < 1.0 and dip_dev[~inside].max() < 1.2  # noise only
    assert heading_dev[~inside].max() < 3.0  # 0.2 µT noise on a 27.5 µT horizontal field
    # the default (horizontal, ⟂ north) mostly turns the heading: ≈ atan(12 / 27.5) ≈ 24°,
    # the norm by only ≈ +1.5 µT and the dip by ≈ −2.4° (the hard case for a norm/dip test)
    assert np.median(heading_dev[full]) > 18.0
    assert np.median(norm_dev[full]) > 0.7 and np.median(dip_dev[full]) > 1.5


def test_disturbance_is_seeded_and_configurable() -> None:
    a = MagDisturbance().resolved(0, 3.0, 9.0)
    assert a == MagDisturbance().resolved(0, 3.0, 9.0)
    assert a.field_ut != MagDisturbance().resolved(1, 3.0, 9.0).field_ut
    assert a.field_ut is not None and np.linalg.norm(a.field_ut) == pytest.approx(12.0)
    fixed = MagDisturbance(field_ut=(0.0, 0.0, 20.0), frame="sensor", start_s=4.0,
                           end_s=6.0, ramp_s=0.5)
    env = fixed.envelope(np.array([3.9, 4.25, 4.5, 5.0, 5.75, 6.1]))
    np.testing.assert_allclose(env, [0.0, 0.5, 1.0, 1.0, 0.5, 0.0], atol=1e-12)
    w = walk(3, "ideal", mag_disturbance=fixed)
    plain = walk(3, "ideal")
    m = w.recording.modules["right_shank"].mag
    p = plain.recording.modules["right_shank"].mag
    assert m is not None and p is not None
    k = int(np.searchsorted(w.time_s, 5.0))
    np.testing.assert_allclose(m[k] - p[k], [0.0, 0.0, 20.0], atol=1e-9)  # in sensor axes
    with pytest.raises(ValueError):
        MagDisturbance(start_s=1.0, end_s=1.5, ramp_s=1.0)
    with pytest.raises(ValueError):
        walk(3, "ideal", mag_disturbance=MagDisturbance(module="M9"))


# --- B/C: joint-axis identification and constraint-based flexion ---------------------------


@pytest.mark.parametrize("side", SIDES)
def test_axes_recover_the_true_hinge_axis(side: str) -> None:
    """Both sides, with the lab's seeded mounting misalignments (up to 10° per module), from
    the recorded (biased, noisy) clean gyros: within 2° of the axes of the true motion (see
    :func:`true_rate_axes`; the exact-hinge test below checks the method itself)."""
    w = session(0)
    res = constraint_knee_flexion(w.recording)[f"{side}_knee"]
    t = true_rate_axes(w, side)
    e1, e2 = angle_deg(res.axes.j1, t.j1), angle_deg(res.axes.j2, t.j2)
    assert e1 < 2.0 and e2 < 2.0, (e1, e2)
    # signs: pointing right, like the segments' ISB Z (project convention)
    z = np.array([0.0, 0.0, 1.0])
    assert res.axes.j1 @ rotate(quat_conjugate(w.truth.mount_quat[f"{side}_thigh"]), z) > 0.9
    assert res.axes.j2 @ rotate(quat_conjugate(w.truth.mount_quat[f"{side}_shank"]), z) > 0.9


def test_axis_identification_on_an_exact_hinge() -> None:
    """A pure hinge built from the walk's thigh motion: the axes come back to < 0.1°."""
    w = session(0, "ideal")
    g1 = w.truth.gyr_rad_s["right_thigh"]
    rng = np.random.default_rng(5)
    j1 = rng.normal(size=3)
    j1 /= np.linalg.norm(j1)
    flex = np.radians(w.truth.joint_angles_deg["right_knee"][:, 0])
    rate = np.gradient(flex, w.time_s)
    mount = rng.normal(size=4)
    mount /= np.linalg.norm(mount)  # fixed shank-sensor mounting: shank → thigh-hinge frame
    q_rel = quat_multiply(quat_from_rotvec(-flex[:, None] * j1), mount)
    g2 = rotate(quat_conjugate(q_rel), g1 - rate[:, None] * j1)
    ax = identify_hinge_axes(g1, g2)
    assert angle_deg(ax.j1, j1) < 0.1
    assert angle_deg(ax.j2, rotate(quat_conjugate(mount), j1)) < 0.1


@pytest.mark.parametrize("seed", [0, 1])
def test_constraint_flexion_within_2_deg_clean_and_disturbed(seed: int) -> None:
    """Clean profile, both sides: ≈ 0.8–1.0° RMSE, disturbed or not (no magnetometer is used:
    the flexion axes come from the stage-1 inclination, which the field reaches only through
    the filter's shared gyro-bias integral, < 0.001° here). The plain 9-axis filter keeps
    *flexion* within ≈ 1° here too — its heading error (≈ 5° on the disturbed shank) lands in
    the knee's internal rotation (see the message), so this test shows robustness, not a
    flexion rescue."""
    clean, dist = session(seed), session(seed, disturbed=True)
    cals = suit_calibrations(seed, "clean")
    a_clean = analyse_recording(clean.recording, calibrations=cals)
    a_dist = analyse_recording(dist.recording, calibrations=cals)
    for side in SIDES:
        knee = f"{side}_knee"
        truth = clean.truth.joint_angles_deg[knee]
        c_clean = a_clean.constraint_knee_flexion_deg[knee]
        c_dist = a_dist.constraint_knee_flexion_deg[knee]
        assert float(np.max(np.abs(c_clean - c_dist))) < 1e-3
        e_c = rmse(c_dist, truth[:, 0])
        e9 = rmse(a_dist.joint_angles_deg[knee][:, 0], truth[:, 0])
        e9_rot = rmse(a_dist.joint_angles_deg[knee][:, 2], truth[:, 2])
        e9_rot_clean = rmse(a_clean.joint_angles_deg[knee][:, 2], truth[:, 2])
        msg = (f"{knee}: constraint flexion RMSE {e_c:.2f}°; 9-axis disturbed flexion {e9:.2f}°"
               f", internal rotation {e9_rot:.2f}° (undisturbed {e9_rot_clean:.2f}°)")
        assert e_c < 2.0, msg
        if side == "right":
            assert e9_rot > e9_rot_clean + 1.0, msg  # the disturbance does reach the 9-axis
        # the zero is the upright still posture, like the JCS after calibration
        still = clean.time_s < clean.events.still_end_s - 0.5
        assert abs(float(np.mean(c_clean[still]))) < 0.5, msg


def test_the_flexion_carried_on_causally_stays_with_the_truth() -> None:
    """:func:`hinge_flexion` on the rest and the first strides, then
    :class:`HingeFlexionTracker` on the rest of the walk sample by sample (as the live view
    does): the carried-on flexion is within 1.5° of the truth (measured 0.94°) and joins the
    batch start without a step; chunked updates equal one."""
    w = session(0)
    th, sh = w.recording.modules["right_thigh"], w.recording.modules["right_shank"]
    g1, a1, g2, a2 = th.gyro_rates(), th.specific_force(), sh.gyro_rates(), sh.specific_force()
    assert g1 is not None and a1 is not None and g2 is not None and a2 is not None
    rest = int(np.searchsorted(w.time_s, w.events.still_end_s - 0.5))
    cut = int(np.searchsorted(w.time_s, w.events.still_end_s + 3.0))
    off1, off2 = g1[:rest].mean(axis=0), g2[:rest].mean(axis=0)
    g1, g2 = g1 - off1, g2 - off2
    start = hinge_flexion(g1[:cut], a1[:cut], g2[:cut], a2[:cut], 200.0, still=(0, rest))

    def carried(split: int) -> np.ndarray:
        tr = HingeFlexionTracker(start, a1[:rest].mean(axis=0), a2[:rest].mean(axis=0),
                                 g1[cut - 1], g2[cut - 1])
        dt = np.full(g1.shape[0] - cut, 1 / 200.0)
        parts = [slice(cut, cut + split), slice(cut + split, None)]
        return np.concatenate([tr.update(g1[p], a1[p], g2[p], a2[p], dt[p.start - cut:
                                         None if p.stop is None else p.stop - cut])
                               for p in parts])

    tail = carried(100)
    truth = w.truth.joint_angles_deg["right_knee"][cut:, 0]
    assert rmse(tail, truth) < 1.5, rmse(tail, truth)
    assert abs(tail[0] - start.flexion_deg[-1]) < 1.0
    np.testing.assert_allclose(carried(7), tail, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_clipped_swings_do_not_unpair_the_axes_at_the_live_rate(seed: int) -> None:
    """A live capture's own recording (40 Hz LIVE increments) of the paper's ±250 °/s suit:
    a frame with one clipped sample is flagged whole, so 14 % of the shank's frames — the
    swings — drop out of the identification. The stance samples left can correlate either
    way, and pairing the axis signs on them alone flipped one axis: flexion 19.6° / 19.4° off
    (the thigh's and shank's swings added instead of subtracted). Paired on every moving
    sample (a clipped rate keeps its sign) it is 4.7–4.9°, as at the full rate."""
    from hardware.decoded import frames_to_recording
    from hardware.device import default_config, device_stream
    from hardware.frames import ConfigFrame, DataFrame
    from hardware.protocol import FrameDecoder, encode_frame

    w = session(seed, "paper_hardware")
    wire = b"".join(encode_frame(f) for f in device_stream(w.recording, default_config("at"),
                                                           loop=False))
    frames = FrameDecoder().feed(wire)
    config = next(f.config for f in frames if isinstance(f, ConfigFrame))
    live = frames_to_recording([f for f in frames if isinstance(f, DataFrame)], config)
    shank = live.modules["right_shank"]
    assert shank.gyr_valid is not None and 0.08 < 1.0 - shank.gyr_valid.mean() < 0.3
    idx = np.searchsorted(np.round(w.time_s, 6), np.round(shank.time_s, 6))
    for knee, result in constraint_knee_flexion(live).items():
        truth = w.truth.joint_angles_deg[knee][idx, 0]
        assert rmse(result.flexion_deg, truth) < 6.0, (knee, rmse(result.flexion_deg, truth))


def test_paper_hardware_is_reported_not_hidden() -> None:
    """paper_hardware (±250 °/s gyro: the shank clips for ≈ 12 % of the walk; 5 Hz DLPF with
    ≈ 45 ms lag): the constraint flexion does NOT meet 2° — ≈ 4.5–5° RMSE on both sides (the
    lag alone is ≈ 1.5° of it; clipped samples lean on the accelerometer angle,
    ``saturated_tau_s``). The plain 9-axis JCS flexion is worse on this profile (shown in the
    message; ≈ 35° while the stage-1 extensions are being built beside this)."""
    w = session(0, "paper_hardware")
    an = analyse_recording(w.recording, calibrations=suit_calibrations(0, "paper_hardware"))
    for side in SIDES:
        knee = f"{side}_knee"
        truth = w.truth.joint_angles_deg[knee][:, 0]
        e_c = rmse(an.constraint_knee_flexion_deg[knee], truth)
        e9 = rmse(an.joint_angles_deg[knee][:, 0], truth)
        assert e_c < 6.0, f"{knee}: constraint {e_c:.2f}°, 9-axis {e9:.2f}°"


def test_wrong_axes_give_large_errors() -> None:
    """Mutation check: the same data with the shank axis flipped, or a random axis pair,
    must be far from the truth (so the 2° results above are the axes' doing)."""
    w = session(0)
    th, sh = w.recording.modules["right_thigh"], w.recording.modules["right_shank"]
    g1, g2, a1, a2 = th.gyro_rates(), sh.gyro_rates(), th.specific_force(), sh.specific_force()
    assert g1 is not None and g2 is not None and a1 is not None and a2 is not None
    still = (0, int(np.searchsorted(w.time_s, w.events.still_end_s - 0.5)))
    good = hinge_flexion(g1, a1, g2, a2, 200.0, still=still)
    truth = w.truth.joint_angles_deg["right_knee"][:, 0]
    assert rmse(good.flexion_deg, truth) < 2.0
    ax = good.axes
    flipped = HingeAxes(ax.j1, -ax.j2, ax.rms_residual_rad_s, ax.iterations, ax.samples)
    bad = hinge_flexion(g1, a1, g2, a2, 200.0, still=still, axes=flipped)
    assert rmse(bad.flexion_deg, truth) > 15.0
    rng = np.random.default_rng(1)
    r1, r2 = rng.normal(size=3), rng.normal(size=3)
    rand = HingeAxes(r1 / np.linalg.norm(r1), r2 / np.linalg.norm(r2), 0.0, 0, 0)
    bad = hinge_flexion(g1, a1, g2, a2, 200.0, still=still, axes=rand)
    assert rmse(bad.flexion_deg, truth) > 10.0


def test_analysis_field_is_optional() -> None:
    w = session(0)
    an = analyse_recording(w.recording, constraint_knees=False)
    assert an.constraint_knee_flexion_deg == {}
    single = type(w.recording)(modules={k: v for k, v in w.recording.modules.items()
                                        if k != "left_shank"},
                               config=w.recording.config, source="test")
    an = analyse_recording(single)
    assert set(an.constraint_knee_flexion_deg) == {"right_knee"}


# --- D: the relative heading from the hinge (Laidig et al. 2017) -------------------------


@cache
def extended_analysis(seed: int, disturbed: bool = False) -> Analysis:
    return analyse_recording(session(seed, disturbed=disturbed).recording, EXTENDED,
                             calibrations=suit_calibrations(seed, "clean"))


def angle_rmse3(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    d = (est - truth + 180.0) % 360.0 - 180.0
    return np.asarray(np.sqrt(np.mean(d * d, axis=0)))


def test_heading_offset_recovers_a_turned_shank() -> None:
    """The true orientations with the shank turned by a slow known δ(t) about the vertical:
    the estimate undoes it to within a fraction of a degree (relative to the still period:
    the lab's knee is not an exact hinge, and its walking-mean rotation shows as ≈ 1°)."""
    w = session(0)
    tr = w.truth
    axes = true_rate_axes(w, "right")
    t = w.time_s
    turn = np.radians(20.0) * np.clip((t - 3.5) / 3.0, 0.0, 1.0)  # a ramp during the walk
    q_shank = apply_heading_offset(tr.sensor_quat["right_shank"], turn)
    still = (0, int(np.searchsorted(t, w.events.still_end_s - 0.5)))
    hh = hinge_heading_offset(tr.sensor_quat["right_thigh"], q_shank, axes.j1, axes.j2,
                              200.0, still=still)
    ref = hinge_heading_offset(tr.sensor_quat["right_thigh"], tr.sensor_quat["right_shank"],
                               axes.j1, axes.j2, 200.0, still=still)
    err = np.degrees(hh.offset_rad + turn - ref.offset_rad)  # what the turn adds
    mid = (t > 5.0) & (t < 6.0)  # a window's half-width off the ramp's corners
    assert np.abs(err[mid]).max() < 0.35, np.abs(err[mid]).max()
    assert rmse(err, 0.0 * err) < 1.0  # the corners are rounded over the window
    assert np.abs(np.degrees(ref.offset_rad)).max() < 3.0  # the lab's non-hinge part
    assert hh.interpolated_share == 0.0
    # a vertical "axis" carries no heading: refused, not guessed
    with pytest.raises(ValueError):
        hinge_heading_offset(tr.sensor_quat["right_thigh"][:400], q_shank[:400],
                             rotate(quat_conjugate(tr.sensor_quat["right_thigh"][0]),
                                    [0.0, 0.0, 1.0]),
                             rotate(quat_conjugate(q_shank[0]), [0.0, 0.0, 1.0]), 200.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_constraint_knee_angles_within_2_deg_under_a_shank_disturbance(seed: int) -> None:
    """Clean walk, the default 12 µT field at the right shank (it turns the field, the
    extended filter's norm/dip test cannot see it): the 9-axis knee rotation is ≈ 4.3° off,
    the constraint-heading knee angles are within 2° on all three (≈ 0.3/0.7/0.6°)."""
    w = session(seed, disturbed=True)
    an = extended_analysis(seed, disturbed=True)
    for side in SIDES:
        knee = f"{side}_knee"
        truth = w.truth.joint_angles_deg[knee]
        e_c = angle_rmse3(an.constraint_knee_angles_deg[knee], truth)
        e9 = angle_rmse3(an.joint_angles_deg[knee], truth)
        msg = f"{knee}: constraint {e_c.round(2)}°, 9-axis {e9.round(2)}°"
        assert np.all(e_c < 2.0), msg
        if side == "right":
            assert e9[2] > 2.5, msg  # the disturbance does reach the 9-axis knee rotation
            assert e_c[2] < e9[2] - 2.0, msg


@pytest.mark.parametrize("seed", [0, 1])
def test_constraint_knee_angles_undisturbed_cost_little(seed: int) -> None:
    """Undisturbed: the 9-axis knee is excellent (≈ 0.3/0.1/0.1°); the constraint heading
    costs ≈ +0.2° adduction and ≈ +0.6° rotation (the lab knee's mean internal rotation in
    gait, +1° off standing, looks to a hinge like a heading error). Margin 1°."""
    w = session(seed)
    an = extended_analysis(seed)
    for side in SIDES:
        knee = f"{side}_knee"
        truth = w.truth.joint_angles_deg[knee]
        e_c = angle_rmse3(an.constraint_knee_angles_deg[knee], truth)
        e9 = angle_rmse3(an.joint_angles_deg[knee], truth)
        assert np.all(e_c < e9 + 1.0), f"{knee}: constraint {e_c.round(2)}°, 9-axis {e9.round(2)}°"


def test_constraint_knee_angles_mutations_fail() -> None:
    """The 2° result is the constraint's doing: δ ≡ 0 is the 9-axis knee (rotation > 2.5°).
    A *flipped* axis is harmless by design: it adds 180° to every sample's offset, and the
    still period's offset, subtracted, takes it out again. A wrong axis pair costs less than
    one might think (a random pair: rotation ≈ 1.8° instead of 0.7°) — anchored at the still
    period and averaged over seconds, any two sensor-fixed horizontal-ish vectors carry
    most of the relative heading; the hinge axes remove the walking-time bias."""
    w = session(0, disturbed=True)
    an = extended_analysis(0, disturbed=True)
    assert an.alignment is not None
    truth = w.truth.joint_angles_deg["right_knee"]
    ax = an.hinge_axes["right_knee"]  # the analysis' hinge (fusion.analysis._knee_axes)

    def knee_angles(j1: np.ndarray, j2: np.ndarray) -> np.ndarray:
        assert an.alignment is not None
        ang, _ = constraint_knee_angles(an.sensor_quat, an.alignment,
                                        {"right_knee": (j1, j2)}, 200.0)
        return ang["right_knee"]

    good = knee_angles(ax.j1, ax.j2)
    np.testing.assert_allclose(an.constraint_knee_angles_deg["right_knee"], good)
    e_good = angle_rmse3(good, truth)
    assert np.all(e_good < 2.0), e_good
    zero = segment_orientations(an.sensor_quat, an.alignment)  # δ ≡ 0
    e0 = angle_rmse3(joint_angles(zero)["right_knee"], truth)
    assert e0[2] > 2.5, e0
    np.testing.assert_allclose(knee_angles(ax.j1, -ax.j2), good, atol=1e-6)
    rng = np.random.default_rng(2)
    e_rand = angle_rmse3(knee_angles(rng.normal(size=3), rng.normal(size=3)), truth)
    assert e_rand[2] > e_good[2] + 0.7, (e_rand, e_good)  # measured 1.84° vs 0.66°


def _tracked_knee(an: Analysis, w: SyntheticWalk, split: int | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The right knee with the shank's heading from the causal tracker (the live view's
    method), fed in two chunks at ``split``: (angles, δ)."""
    assert an.alignment is not None
    knees = constraint_knee_flexion(w.recording, still=an.alignment.still)
    ax = knees["right_knee"].axes
    q1, q2 = an.sensor_quat["right_thigh"], an.sensor_quat["right_shank"]
    mid = sum(an.alignment.still) // 2
    tracker = HingeHeadingTracker(ax.j1, ax.j2, q1[mid], q2[mid])
    dt = np.concatenate([[0.0], np.diff(an.time_s)])
    cut = q1.shape[0] if split is None else split
    delta = np.concatenate([tracker.update(q1[:cut], q2[:cut], dt[:cut]),
                            tracker.update(q1[cut:], q2[cut:], dt[cut:])])
    quats = {"right_thigh": q1, "right_shank": apply_heading_offset(q2, delta)}
    joint = tuple(j for j in JOINTS if j.name == "right_knee")
    return joint_angles(segment_orientations(quats, an.alignment), joint)["right_knee"], delta


@pytest.mark.parametrize("seed", [0, 1])
def test_the_causal_tracker_holds_a_disturbed_knee_as_the_batch_method(seed: int) -> None:
    """The live view's form of the method sees only the past (an exponential window, the
    outlier weights against the estimate so far): under the 12 µT shank field its knee is
    within 2° on all three angles (measured ≈ 0.3/0.4/0.85° on seeds 0–1) where the 9-axis
    rotation is > 2.5° off; undisturbed it costs < 1° over the 9-axis knee; chunked updates
    equal one update."""
    w = session(seed, disturbed=True)
    an = extended_analysis(seed, disturbed=True)
    truth = w.truth.joint_angles_deg["right_knee"]
    tracked, delta = _tracked_knee(an, w)
    e_t = angle_rmse3(tracked, truth)
    e9 = angle_rmse3(an.joint_angles_deg["right_knee"], truth)
    assert np.all(e_t < 2.0) and e9[2] > 2.5 and e_t[2] < e9[2] - 2.0, (e_t, e9)
    _, delta2 = _tracked_knee(an, w, split=int(0.4 * delta.size))
    np.testing.assert_array_equal(delta, delta2)
    w0, an0 = session(seed), extended_analysis(seed)
    e_t0 = angle_rmse3(_tracked_knee(an0, w0)[0], w0.truth.joint_angles_deg["right_knee"])
    e90 = angle_rmse3(an0.joint_angles_deg["right_knee"], w0.truth.joint_angles_deg["right_knee"])
    assert np.all(e_t0 < e90 + 1.0), (e_t0, e90)
    with pytest.raises(ValueError):  # a vertical axis at the still pose gives no zero
        q = an.sensor_quat["right_thigh"][0]
        up = rotate(quat_conjugate(q), [0.0, 0.0, 1.0])
        HingeHeadingTracker(up, up, q, q)


def test_constraint_knee_angles_field_is_optional() -> None:
    w = session(0)
    an = analyse_recording(w.recording, constraint_knees=False)
    assert an.constraint_knee_angles_deg == {}
    an = extended_analysis(0)
    assert set(an.constraint_knee_angles_deg) == {"left_knee", "right_knee"}
    for v in an.constraint_knee_angles_deg.values():
        assert v.shape == (w.time_s.size, 3)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_turned_shank_field_is_flagged_by_the_hinge(seed: int) -> None:
    """The 12 µT field at the right shank only turns the field (no norm/dip test sees it);
    the hinge does: the right shank's heading deviation exceeds the page's flag, the left
    shank's and both undisturbed ones stay under it (measured ≤ 1.4° vs 6–8°)."""
    from fusion.hinge_heading import DEVIATION_FLAG_DEG

    disturbed = extended_analysis(seed, disturbed=True).quality
    clean = extended_analysis(seed).quality
    assert disturbed["right_shank"].hinge_heading_deviation_deg is not None
    assert disturbed["right_shank"].hinge_heading_deviation_deg > DEVIATION_FLAG_DEG
    assert disturbed["right_shank"].magnetic_disturbance_share == 0.0  # invisible to norm/dip
    for q in (disturbed["left_shank"], clean["left_shank"], clean["right_shank"]):
        assert q.hinge_heading_deviation_deg is not None
        assert q.hinge_heading_deviation_deg < 0.5 * DEVIATION_FLAG_DEG, q
    assert disturbed["right_thigh"].hinge_heading_deviation_deg is None  # shanks carry it
