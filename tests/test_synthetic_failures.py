"""The synthetic lab's failure modes of the real recordings (issue 14), and what today's
analysis makes of them.

Each option is checked for what it changes (one module's signals, never the truth's bones)
and what it leaves alone; the ``test_today_*`` tests pin today's failure, measured through
the helpers below, so the fix can flip them (assert the fixed numbers instead).
"""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from fusion import Analysis, FilterSettings, analyse_recording
from fusion.joint_axis import HingeFlexion, constraint_knee_flexion
from fusion.recording import ModuleSignals, Recording
from fusion.rest import detect_still, initial_still_period
from fusion.rotations import quat_conjugate, quat_multiply, rotate
from fusion.synthetic import (
    Fidget,
    MagRotation,
    SoftTissue,
    SyntheticWalk,
    suit_calibrations,
    walk,
    walk_with_turn_and_pause,
)

SIDES = ("left", "right")
EXTENDED = FilterSettings.extended()
SHARED = Path(os.environ.get("GAITDASH_SHARED",
                             Path(__file__).resolve().parents[1].parent / "shared"))
NEURA = SHARED / "data" / "neura-walk"
#: neura-walk sensor ids by segment (../shared/README.md)
NEURA_IDS = {"pelvis": "00B40B91", "left_thigh": "00B40C45", "right_thigh": "00B40C3C",
             "left_shank": "00B40C44", "right_shank": "00B40C47", "left_foot": "00B40C55",
             "right_foot": "00B40C48"}


# --- measurement helpers (reuse these when the fixes land) --------------------------------


def knee_rmse_deg(an: Analysis, w: SyntheticWalk, side: str, *,
                  constraint: bool = False) -> np.ndarray:
    """(flexion, adduction, internal rotation) RMSE (deg, wrapped) of one knee against the
    truth over the whole session: the 9-axis JCS knee, or with ``constraint`` the knee with
    the hinge-constraint heading (``constraint_knee_angles_deg``)."""
    knee = f"{side}_knee"
    est = (an.constraint_knee_angles_deg if constraint else an.joint_angles_deg)[knee]
    d = (est - w.truth.joint_angles_deg[knee] + 180.0) % 360.0 - 180.0
    return np.asarray(np.sqrt(np.mean(d * d, axis=0)))


def true_hinge_axes(w: SyntheticWalk, side: str) -> tuple[np.ndarray, np.ndarray]:
    """The knee's anatomical flexion axis (the thigh's and shank's ISB Z, the JCS e1) in the
    thigh and shank sensor frames, from the truth's mountings. The lab's knee is not an exact
    hinge (±5° rotation, ±2.5° adduction with flexion), so on the default walk the gyro
    identification lands ≈ 11° (thigh) and ≈ 7° (shank) from these."""
    z = np.array([0.0, 0.0, 1.0])
    return (rotate(quat_conjugate(w.truth.mount_quat[f"{side}_thigh"]), z),
            rotate(quat_conjugate(w.truth.mount_quat[f"{side}_shank"]), z))


def axis_angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    """Angle (deg) between two axes, sign folded (the identification is blind to signs)."""
    return float(np.degrees(np.arccos(min(1.0, abs(float(u @ v))))))


def identified_knees(rec: Recording) -> dict[str, HingeFlexion]:
    """The knees as the analysis identifies them (gyro hinge axes, Seel et al. 2014)."""
    return constraint_knee_flexion(rec)


def hinge_axis_errors_deg(w: SyntheticWalk, side: str) -> tuple[float, float]:
    """(thigh, shank): how far (deg) the identified hinge axes lie from the anatomical ones."""
    axes = identified_knees(w.recording)[f"{side}_knee"].axes
    j1, j2 = true_hinge_axes(w, side)
    return axis_angle_deg(axes.j1, j1), axis_angle_deg(axes.j2, j2)


def axis_elevation_deg(axis: np.ndarray, still_acc: np.ndarray) -> float:
    """How far (deg) a sensor-frame axis points out of the horizontal while standing (the
    still accelerometer gives 'up'): a knee's flexion axis is near 0°. Needs no orientation,
    so the same number is measured on real recordings."""
    up = still_acc.mean(axis=0)
    up /= np.linalg.norm(up)
    return float(np.degrees(np.arcsin(min(1.0, abs(float(axis @ up))))))


def constraint_flexion_rmse_deg(w: SyntheticWalk, side: str) -> float:
    """Magnetometer-free (hinge) knee flexion RMSE (deg) against the truth."""
    flex = identified_knees(w.recording)[f"{side}_knee"].flexion_deg
    truth = w.truth.joint_angles_deg[f"{side}_knee"][:, 0]
    return float(np.sqrt(np.mean((flex - truth) ** 2)))


def long_axis_rate_rms(sig: ModuleSignals, still: slice, walking: np.ndarray
                       ) -> tuple[float, float]:
    """A limb module's rate about its segment's long axis ('up' while standing, from the
    still accelerometer), RMS over ``walking`` (rad/s), and the angle (deg) between its
    principal rotation axis and that long axis — for a rigid thigh ≈ 0.3 rad/s and ≈ 90°."""
    gyr, acc = sig.gyro_rates(), sig.specific_force()
    assert gyr is not None and acc is not None
    g = gyr - gyr[still].mean(axis=0)
    up = acc[still].mean(axis=0)
    up /= np.linalg.norm(up)
    _, _, vt = np.linalg.svd(g[walking], full_matrices=False)
    return (float(np.sqrt(np.mean((g[walking] @ up) ** 2))),
            90.0 - axis_elevation_deg(vt[0], acc[still]))


def joint_angles_withheld(an: Analysis) -> str | None:
    """Why the analysis gave no joint angles (None: it gave them)."""
    return an.withheld.get("joint_angles")


def steady_walking(w: SyntheticWalk) -> np.ndarray:
    """Samples of steady gait: the walks without their first and last 1.5 s."""
    t = w.time_s
    return np.asarray((t > w.events.still_end_s + 1.5) & (t < w.events.walk_end_s - 1.5))


@cache
def session(seed: int, option: str = "", profile: str = "clean") -> SyntheticWalk:
    opts: dict[str, dict[str, object]] = {
        "": {}, "rotation": {"mag_rotation": MagRotation()},
        "soft": {"soft_tissue": SoftTissue()},
        "fidget": {"fidget": Fidget(), "still_s": 5.0}}
    return walk(seed, profile, **opts[option])  # type: ignore[arg-type]


@cache
def extended_analysis(seed: int, option: str = "") -> Analysis:
    return analyse_recording(session(seed, option).recording, EXTENDED,
                             calibrations=suit_calibrations(seed, "clean"))


def _same_except(a: SyntheticWalk, b: SyntheticWalk, segment: str, channels: tuple[str, ...]
                 ) -> None:
    """Every other module bit-identical; ``segment`` differs only in ``channels``."""
    for seg, sig in a.recording.modules.items():
        other = b.recording.modules[seg]
        for name in ("gyr_rad_s", "acc_m_s2", "mag", "ref_quat"):
            x, y = getattr(sig, name), getattr(other, name)
            if seg == segment and name in channels:
                assert not np.array_equal(x, y), (seg, name)
            else:
                assert np.array_equal(x, y), (seg, name)
    for name in ("segment_quat", "joint_angles_deg", "mag_ut"):
        da, db = getattr(a.truth, name), getattr(b.truth, name)
        for k in da:  # a moving module's own earth field (sensor axes) moves with it
            if not (name == "mag_ut" and k == segment and "gyr_rad_s" in channels):
                assert np.array_equal(da[k], db[k]), (name, k)


# --- 1. a magnetometer heading wrong by a constant ----------------------------------------


def test_mag_rotation_turns_one_field_keeping_norm_and_dip() -> None:
    """Ideal profile: the left shank's magnetometer sees the earth field turned by exactly
    +110° about the vertical (counter-clockwise seen from above), standing included, with
    the earth's norm and dip; an accelerometer+magnetometer heading of that module is 110°
    clockwise of the truth. Nothing else changes."""
    rot, plain = walk(3, "ideal", mag_rotation=MagRotation()), walk(3, "ideal")
    assert rot.mag_rotation == MagRotation(module="M3", heading_deg=110.0)
    assert rot.recording.metadata["mag_rotation"] == {"module": "M3", "heading_deg": 110.0}
    assert "mag_rotation" not in plain.recording.metadata
    _same_except(rot, plain, "left_shank", ("mag",))
    m = rot.recording.modules["left_shank"].mag
    assert m is not None
    earth = rotate(rot.truth.sensor_quat["left_shank"], m)  # the field it saw, in ENU
    e0 = rot.truth.earth_field_ut
    np.testing.assert_allclose(np.linalg.norm(earth, axis=1), np.linalg.norm(e0), rtol=1e-12)
    np.testing.assert_allclose(earth[:, 2], e0[2], atol=1e-9)  # same dip
    azimuth = np.degrees(np.arctan2(earth[:, 1], earth[:, 0]) - np.arctan2(e0[1], e0[0]))
    np.testing.assert_allclose((azimuth + 180.0) % 360.0 - 180.0, 110.0, atol=1e-9)
    from fusion.rotations import quat_from_acc_mag
    acc = rot.recording.modules["left_shank"].acc_m_s2
    assert acc is not None
    q = quat_from_acc_mag(acc[:200], m[:200])
    err = quat_multiply(q, quat_conjugate(rot.truth.sensor_quat["left_shank"][:200]))
    turn_ccw = np.degrees(2.0 * np.arctan2(err[:, 3], err[:, 0]))
    np.testing.assert_allclose(turn_ccw, -110.0, atol=1e-6)  # 110° clockwise of the truth
    with pytest.raises(ValueError):
        walk(3, "ideal", mag_rotation=MagRotation(module="M9"))
    with pytest.raises(ValueError):
        MagRotation(heading_deg=float("nan"))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_turned_shank_field_is_named_and_its_knee_holds(seed: int) -> None:
    """The left shank's field turned by 110° for the whole walk (norm and dip unchanged: the
    real neura-walk left shank). With every magnetometer heading kept (``body_headings=False``,
    the analysis before issue 14) the left 9-axis knee is 25° off in flexion and 15° in
    adduction (measured 25.6/14.9/2.9° seed 0, 25.5/15.0/2.9° seed 1), the hinge-heading knee
    as far (zeroed at the standing posture, whose heading is the bad one), and neither the
    hinge deviation nor the norm/dip check flags it. With the body's check the shank is named,
    its joints take the knee constraint's heading, and the left knee is within 1.5° on every
    angle (measured 0.29/0.22/0.72° and 0.31/0.19/0.73°), the right knee untouched."""
    w, an = session(seed, "rotation"), extended_analysis(seed, "rotation")
    before = analyse_recording(w.recording, EXTENDED, body_headings=False,
                               calibrations=suit_calibrations(seed, "clean"))
    left, right = knee_rmse_deg(an, w, "left"), knee_rmse_deg(an, w, "right")
    left_c = knee_rmse_deg(an, w, "left", constraint=True)
    left_before = knee_rmse_deg(before, w, "left")
    msg = (f"9-axis left knee {left.round(2)}°, hinge-heading {left_c.round(2)}°, right "
           f"{right.round(2)}°, without the check {left_before.round(1)}°")
    assert left_before[0] > 15.0 and left_before[1] > 8.0, msg  # the failure it fixes
    assert np.all(left < 1.5) and np.all(left_c < 1.5), msg
    assert np.all(right < 1.0), msg
    chk = an.quality["left_shank"].heading_check
    assert chk is not None and chk.replaced and chk.reference == "left_thigh", chk
    assert 90.0 < abs(chk.deviation_deg["left_thigh"]) < 130.0, chk
    for seg in ("left_thigh", "left_foot", "right_thigh", "right_shank", "right_foot"):
        other = an.quality[seg].heading_check
        assert other is not None and not other.replaced, (seg, other)
    assert sum("contradicts the body" in n for n in an.notes) == 1, an.notes


def test_mag_rotation_in_walk_with_turn_and_pause() -> None:
    w = walk_with_turn_and_pause(0, "clean", mag_rotation=MagRotation("M6", -45.0))
    plain = walk_with_turn_and_pause(0, "clean")
    _same_except(w, plain, "right_shank", ("mag",))
    assert w.recording.metadata["mag_rotation"] == {"module": "M6", "heading_deg": -45.0}


# --- 2. a knee whose hinge identification is poor -----------------------------------------


def test_soft_tissue_moves_the_module_not_the_bone() -> None:
    """The left thigh module rolls on its segment: its gyro, accelerometer and magnetometer
    change, nothing else does (bones, joint angles, the other modules); the truth's sensor
    orientation is segment ⊗ motion ⊗ mount, the motion the identity while standing. In
    steady walking the module turns about the thigh's long axis at ≈ 1.16 rad/s RMS with
    its principal rotation axis ≈ 53° from it (the bare lab thigh: 0.27 rad/s, 88°; the
    real neura-walk thighs: see test_real_thighs_turn_about_their_long_axis)."""
    w, plain = session(0, "soft"), session(0)
    _same_except(w, plain, "left_thigh", ("gyr_rad_s", "acc_m_s2", "mag", "ref_quat"))
    tr = w.truth
    assert set(tr.sensor_motion_quat) == {"left_thigh"} and plain.truth.sensor_motion_quat == {}
    np.testing.assert_allclose(
        quat_multiply(quat_multiply(tr.segment_quat["left_thigh"],
                                    tr.sensor_motion_quat["left_thigh"]),
                      tr.mount_quat["left_thigh"]), tr.sensor_quat["left_thigh"], atol=1e-12)
    stand = w.time_s < w.events.still_end_s
    np.testing.assert_array_equal(tr.sensor_motion_quat["left_thigh"][stand],
                                  np.tile([1.0, 0.0, 0.0, 0.0], (int(stand.sum()), 1)))
    assert w.recording.metadata["soft_tissue"]["modules"] == ["M2"]
    still = slice(0, int(2.5 * 200))
    rate, princ = long_axis_rate_rms(w.recording.modules["left_thigh"], still,
                                     steady_walking(w))
    rate0, princ0 = long_axis_rate_rms(plain.recording.modules["left_thigh"], still,
                                       steady_walking(plain))
    assert 1.0 < rate < 1.35 and 45.0 < princ < 60.0, (rate, princ)
    assert rate0 < 0.4 and princ0 > 80.0, (rate0, princ0)
    # the module stays where it is strapped: the artefact is a roll, not a slide
    shift = np.linalg.norm(tr.site_position_m["left_thigh"] - plain.truth.site_position_m[
        "left_thigh"], axis=1)
    assert shift.max() < 0.03
    with pytest.raises(ValueError):
        SoftTissue(modules=("M1",))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_today_soft_tissue_spoils_the_hinge_axes(seed: int) -> None:
    """Today: the left thigh's soft-tissue roll tilts its identified hinge axis ≈ 40° from
    the anatomical one (measured 39.7–40.0° on seeds 0–3; default walk 11.2°), out of the
    horizontal at standing by as much (real neura-walk thighs: 35–48°, where a knee's axis
    lies near 0°), while the shank's stays near its default (8.6–9.3° vs 6.8°) and the
    right knee (no artefact) is exactly the default walk's. The hinge flexion is 2.7–7.4°
    off instead of 0.8–1.0°, and the hinge-heading knee rotation 10.3° (9-axis 5.6°, the
    roll itself); it does not diverge here (the real walk's 1000° also needs its noisy
    accelerometer angle: see the issue-14 synthetic-lab report). Fixed, the identified axes
    must come back near the default walk's — or the hinge must be marked unusable."""
    w, plain = session(seed, "soft"), session(seed)
    thigh, shank = hinge_axis_errors_deg(w, "left")
    thigh0, shank0 = hinge_axis_errors_deg(plain, "left")
    knee = identified_knees(w.recording)["left_knee"]
    stand = w.recording.modules["left_thigh"].acc_m_s2
    assert stand is not None
    elevation = axis_elevation_deg(knee.axes.j1, stand[:int(2.5 * 200)])
    flex, flex0 = constraint_flexion_rmse_deg(w, "left"), constraint_flexion_rmse_deg(plain,
                                                                                      "left")
    msg = (f"identified axes vs anatomical: thigh {thigh:.1f}° (default {thigh0:.1f}°), shank "
           f"{shank:.1f}° (default {shank0:.1f}°); thigh axis elevation at standing "
           f"{elevation:.1f}°; hinge flexion RMSE {flex:.1f}° (default {flex0:.1f}°)")
    assert thigh0 < 15.0 and shank0 < 10.0, msg
    assert thigh > 30.0 and thigh > thigh0 + 20.0, msg  # today: badly identified
    assert shank < 12.0, msg
    assert elevation > 25.0, msg
    assert flex > flex0 + 1.0, msg
    assert hinge_axis_errors_deg(w, "right") == hinge_axis_errors_deg(plain, "right")


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_analysis_refuses_the_spoiled_gyro_axes(seed: int) -> None:
    """The same soft-tissue walk through the analysis: Seel's gyro pair departs > 20° from
    the thigh's flexion axis identified from its inclination (which the roll about the long
    axis cannot move), so the inclination axes serve the hinge, and the magnetometer-free
    flexion is within 5° (measured 0.45/0.76/4.53/0.96°; 2.7–7.4° with the gyro axes)."""
    w, an = session(seed, "soft"), extended_analysis(seed, "soft")
    thigh = an.quality["left_thigh"].flexion_axis
    assert thigh is not None
    np.testing.assert_allclose(an.hinge_axes["left_knee"].j1, thigh.axis)  # not the gyro's
    truth = w.truth.joint_angles_deg["left_knee"][:, 0]
    err = float(np.sqrt(np.mean((an.constraint_knee_flexion_deg["left_knee"] - truth) ** 2)))
    assert err < 5.0, err


def test_soft_tissue_options() -> None:
    """Both thighs and a seeded phase; no artefact at all is the plain walk."""
    both = walk(0, "clean", soft_tissue=SoftTissue(modules=("M2", "M5"), phases=None))
    assert set(both.truth.sensor_motion_quat) == {"left_thigh", "right_thigh"}
    off = walk(0, "ideal", soft_tissue=SoftTissue(axial_deg=0.0, wobble_deg=0.0))
    plain = walk(0, "ideal")
    for seg, sig in off.recording.modules.items():
        np.testing.assert_allclose(np.asarray(sig.gyr_rad_s),
                                   np.asarray(plain.recording.modules[seg].gyr_rad_s), atol=1e-9)
    turn = walk_with_turn_and_pause(0, "clean", soft_tissue=SoftTissue())
    assert set(turn.truth.sensor_motion_quat) == {"left_thigh"}


@pytest.mark.skipif(not NEURA.is_dir(), reason=f"neura-walk not found at {NEURA}")
def test_real_thighs_turn_about_their_long_axis() -> None:
    """Why the soft-tissue defaults are what they are, measured on ../shared/data/neura-walk
    (through the upload importer; straight walking 11–14.3 s and 16.8–20.3 s, standing
    0–8 s): both thigh modules turn about their long axis at 1.10–1.15 rad/s RMS, their
    principal rotation axis lies 47–53° from it (a rigid lab thigh: 0.27 rad/s, 88°), and
    the identified knee axes of both thighs point 35–48° out of the horizontal at standing
    (the shanks' 6–15°): the gyro hinge identification fails on both real knees."""
    from app.importers.registry import import_files

    files = sorted((NEURA / "imu").glob("*.txt"))
    res = import_files(files, [f.name for f in files],
                       options={"mapping": {v: k for k, v in NEURA_IDS.items()}})
    rec = res.recording
    t = rec.modules["pelvis"].time_s
    walking = ((t > 11.0) & (t < 14.3)) | ((t > 16.8) & (t < 20.3))
    still = slice(0, 800)
    knees = identified_knees(rec)
    for side in SIDES:
        rate, princ = long_axis_rate_rms(rec.modules[f"{side}_thigh"], still, walking)
        assert rate > 0.9 and princ < 60.0, (side, rate, princ)
        thigh_acc = rec.modules[f"{side}_thigh"].acc_m_s2
        shank_acc = rec.modules[f"{side}_shank"].acc_m_s2
        assert thigh_acc is not None and shank_acc is not None
        axes = knees[f"{side}_knee"].axes
        e1 = axis_elevation_deg(axes.j1, thigh_acc[still])
        e2 = axis_elevation_deg(axes.j2, shank_acc[still])
        assert e1 > 25.0 and e2 < 20.0, (side, e1, e2)


# --- 3. a fidget in the standing window; a capture that starts walking ---------------------


def test_fidget_moves_one_module_in_the_stand_only() -> None:
    """A 5 s stand in which the left thigh fidgets: a few seeded movements of 2–4° with gaps
    under 1 s, so that module has no initial still period while the six others keep theirs;
    after the stand it is back on its mount (its signals bit-identical to the plain walk's
    once the last movement is over); the bones never move."""
    w, plain = session(0, "fidget"), walk(0, "clean", still_s=5.0)
    f = w.fidget
    assert f is not None and len(f.moves) >= 3 and f.end_s == pytest.approx(4.8)
    assert w.recording.metadata["fidget"]["moves"][0]["start_s"] == f.moves[0].start_s
    assert all(2.0 <= m.angle_deg <= 4.0 for m in f.moves)
    gaps = [b.start_s - (a.start_s + a.duration_s) for a, b in zip(f.moves, f.moves[1:],
                                                                   strict=False)]
    assert max(gaps) < 0.6
    _same_except(w, plain, "left_thigh", ("gyr_rad_s", "acc_m_s2", "mag", "ref_quat"))
    after = w.time_s > f.moves[-1].start_s + f.moves[-1].duration_s + 0.01
    for name in ("gyr_rad_s", "acc_m_s2", "mag"):
        np.testing.assert_array_equal(getattr(w.recording.modules["left_thigh"], name)[after],
                                      getattr(plain.recording.modules["left_thigh"], name)[after])
    for seg, sig in w.recording.modules.items():
        gyr, acc = sig.gyro_rates(), sig.specific_force()
        assert gyr is not None and acc is not None
        rest = initial_still_period(gyr, acc, sig.time_s)
        assert (rest is None) == (seg == "left_thigh"), (seg, rest)
    # the other stands are found
    th = w.recording.modules["left_thigh"]
    assert th.gyr_rad_s is not None and th.acc_m_s2 is not None
    runs = detect_still(th.gyr_rad_s, th.acc_m_s2, th.time_s)
    assert runs and all(w.time_s[a] > w.events.walk_end_s - 0.5 for a, _ in runs)
    with pytest.raises(ValueError):
        walk(0, "clean", fidget=Fidget(), capture_start_s=4.0)  # no stand to fidget in
    with pytest.raises(ValueError):
        walk(0, "clean", still_s=0.8, fidget=Fidget())  # too short for one movement


@pytest.mark.parametrize("protocol", ["walk", "turn_and_pause"])
def test_a_fidget_in_the_stand_still_gives_joint_angles(protocol: str) -> None:
    """One fidgeting thigh in a 5 s stand: before issue 14 no joint angles ("no common
    initial still period"). Now the alignment takes the best upright rest anywhere (here a
    stretch of the stand between two fidgets that all seven share) and the fidgeting thigh's
    gyro offset its longest rest (the end stand): the left knee is within 2° in flexion and
    as good in rotation as the undisturbed walk (measured 0.73/4.06/1.66°; the lab's knee
    adduction is 3–6° for every walk)."""
    if protocol == "walk":
        w = session(0, "fidget")
    else:
        w = walk_with_turn_and_pause(0, "clean", still_s=5.0, fidget=Fidget())
    an = analyse_recording(w.recording, EXTENDED)
    assert joint_angles_withheld(an) is None, an.notes
    e = np.sqrt(np.nanmean((an.joint_angles_deg["left_knee"]
                            - w.truth.joint_angles_deg["left_knee"]) ** 2, axis=0))
    assert e[0] < 2.0 and e[2] < 3.0, e
    assert len(an.still_periods_s) >= 1  # later stands exist


def test_capture_starting_while_walking() -> None:
    """``capture_start_s = still_s + 1``: the capture begins a second into the first walk;
    the motion is the plain session's, shifted (to 1e-9), events and phases count from the
    capture's start, the pause is the first upright still window, and the analysis gives
    joint angles from it."""
    plain = walk_with_turn_and_pause(0, "ideal")
    start = 4.0
    w = walk_with_turn_and_pause(0, "ideal", capture_start_s=start)
    k = round(start * 200)
    assert w.time_s.size == plain.time_s.size - k
    for seg in ("pelvis", "right_shank"):
        np.testing.assert_allclose(w.truth.sensor_quat[seg], plain.truth.sensor_quat[seg][k:],
                                   atol=1e-9)
    ev, ev0 = w.events, plain.events
    assert ev.still_end_s == 0.0 and ev.phases[0][0] == "walk" and ev.phases[0][1] == 0.0
    hs0 = ev0.heel_strikes_s["right"] - start
    np.testing.assert_allclose(ev.heel_strikes_s["right"], hs0[hs0 >= 0.0], atol=1e-9)
    assert [p[0] for p in ev.phases] == ["walk", "turn", "pause", "walk", "still"]
    assert w.recording.metadata["capture_start_s"] == start
    assert "capture_start_s" not in plain.recording.metadata
    assert walk(0, "ideal", capture_start_s=0.0).recording.metadata == walk(
        0, "ideal").recording.metadata
    assert w.stride_ranges("right")  # strides still split at the bouts
    clean = walk_with_turn_and_pause(0, "clean", capture_start_s=start)
    an = analyse_recording(clean.recording, EXTENDED)
    # before issue 14: no joint angles; now aligned on the pause, the filters started from
    # it carried back to the first sample: the knees within 2° in flexion over the whole
    # capture, the first seconds included (measured 0.9° left, 0.5° right)
    assert joint_angles_withheld(an) is None, an.notes
    for knee in ("left_knee", "right_knee"):
        e = np.sqrt(np.nanmean((an.joint_angles_deg[knee][:, 0]
                                - clean.truth.joint_angles_deg[knee][:, 0]) ** 2))
        assert e < 2.0, (knee, e)
    pause = next(p for p in ev.phases if p[0] == "pause")
    assert any(a <= pause[1] + 0.5 and b >= pause[2] - 0.5 for a, b in an.still_periods_s), (
        an.still_periods_s, pause)
    with pytest.raises(ValueError):
        walk(0, "ideal", capture_start_s=-1.0)
