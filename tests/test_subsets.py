"""Any subset of the seven segments is analysed with what it supports (issue 14, item 7)."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from fusion import Analysis, FilterSettings, analyse_recording
from fusion.skeleton import BodyDimensions, pose_body
from fusion.synthetic import SyntheticWalk, walk


@cache
def _walk() -> SyntheticWalk:
    return walk(0, "clean")


def _subset(segments: tuple[str, ...]) -> Analysis:
    w = _walk()
    rec = replace(w.recording, modules={s: w.recording.modules[s] for s in segments})
    return analyse_recording(rec, FilterSettings.extended())


def _rmse(an: Analysis, joint: str) -> np.ndarray:
    truth = _walk().truth.joint_angles_deg[joint]
    return np.sqrt(np.nanmean((an.joint_angles_deg[joint] - truth) ** 2, axis=0))


@pytest.mark.parametrize("segments", [("left_foot", "right_foot"), ("pelvis",),
                                      ("pelvis", "left_foot")])
def test_no_joint_no_angles_and_the_page_is_told_why(segments: tuple[str, ...]) -> None:
    an = _subset(segments)
    assert an.joint_angles_deg == {}
    why = an.withheld["joint_angles"]
    assert why.startswith("no joint has both its segments") and "knee" in why, why
    assert why in an.notes
    assert set(an.sensor_quat) == set(segments)  # the orientations are still there


@pytest.mark.parametrize(("segments", "joints"), [
    (("pelvis", "left_thigh", "left_shank", "left_foot"),
     {"left_hip", "left_knee", "left_ankle"}),
    (("left_thigh", "left_shank", "left_foot", "right_thigh", "right_shank", "right_foot"),
     {"left_knee", "left_ankle", "right_knee", "right_ankle"}),
    (("right_thigh", "right_shank"), {"right_knee"}),
])
def test_a_subset_gets_the_joints_it_spans(segments: tuple[str, ...], joints: set[str]) -> None:
    """One leg with the pelvis: that leg's three joints; the legs without the pelvis (the
    body's heading from their flexion axes): knees and ankles; a thigh and shank: the knee.
    Each within 2° of the truth in flexion (measured 0.2–1.9°), as the full suit."""
    an = _subset(segments)
    assert not an.withheld, an.withheld
    assert set(an.joint_angles_deg) == joints
    for j in joints:
        assert _rmse(an, j)[0] < 2.0, (j, _rmse(an, j))


def test_a_shank_and_foot_alone_say_what_they_lack() -> None:
    """Without the pelvis the body's heading comes from the flexion axes, whose sign needs
    a thigh and its shank: a shank and a foot cannot tell left from right of the body."""
    an = _subset(("right_shank", "right_foot"))
    assert an.joint_angles_deg == {}
    assert "need a thigh and its shank" in an.withheld["joint_angles"]


def test_the_3d_body_hangs_a_segment_whose_parent_was_not_recorded() -> None:
    """A knee alone: the thigh hangs from the standing hip, the shank from its knee; the
    unrecorded segments are not drawn."""
    dims = BodyDimensions.from_height(1.75)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    poses = pose_body({"right_thigh": q, "right_shank": q}, dims)
    assert set(poses) == {"right_thigh", "right_shank"}
    full = pose_body({s: q for s in ("pelvis", "right_thigh", "right_shank")}, dims)
    for seg in poses:
        np.testing.assert_allclose(poses[seg].position, full[seg].position)


def test_no_rest_at_all_aligns_from_the_walk_alone() -> None:
    """A capture that is walking from its first sample to its last (no upright rest): the
    functional calibration from walking gives flexion only, its zero the walk's mean posture
    (said in the notes); its shape within 10° of the truth once that offset is removed
    (synthetic 16-step walk, seed 0: 3.6–9.4°); adduction and rotation withheld."""
    w = walk(0, "clean", n_steps=16)
    t = w.time_s
    keep = (t >= w.events.still_end_s + 0.6) & (t < t[-1] - 3.6)
    mods = {s: replace(sig, time_s=sig.time_s[keep] - sig.time_s[keep][0],
                       **{f: getattr(sig, f)[keep] for f in
                          ("gyr_rad_s", "acc_m_s2", "mag", "ref_quat", "gyr_valid",
                           "acc_valid", "mag_valid", "ref_valid")
                          if getattr(sig, f) is not None})
            for s, sig in w.recording.modules.items()}
    an = analyse_recording(replace(w.recording, modules=mods), FilterSettings.extended())
    assert not an.withheld, an.withheld
    assert any("functional calibration" in n for n in an.notes), an.notes
    assert an.range_flags == {}
    for joint, a in an.joint_angles_deg.items():
        d = a[:, 0] - w.truth.joint_angles_deg[joint][keep, 0]
        assert float(np.sqrt(np.nanmean((d - np.nanmean(d)) ** 2))) < 10.0, joint
        assert np.all(np.isnan(a[:, 1:])), joint
