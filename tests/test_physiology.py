"""Physiological ranges: an impossible joint angle is flagged, a gait angle never is."""

from __future__ import annotations

import numpy as np
import pytest

from bench import neura_walk as nw
from fusion import FilterSettings, analyse_recording
from fusion.physiology import PHYSIOLOGICAL_RANGE_DEG, outside_range, range_flags
from fusion.synthetic import walk


def test_limits_hold_the_normal_gait_cycle_and_refuse_the_impossible() -> None:
    knee = np.array([[-5.0, 3.0, 5.0], [65.0, -8.0, -10.0], [-47.0, 0.0, 0.0],
                     [np.nan, np.nan, np.nan], [10.0, 25.0, 0.0]])
    out = outside_range("left_knee", knee)
    assert out.tolist() == [[False] * 3, [False] * 3, [True, False, False], [False] * 3,
                            [False, True, False]]
    f = range_flags("left_knee", knee)
    assert f["flexion"].outside_share == pytest.approx(0.25)  # NaN rows are not counted
    assert f["flexion"].worst_deg == -47.0 and f["adduction"].worst_deg == 25.0
    assert f["internal_rotation"].worst_deg is None
    flex_only = range_flags("right_knee", np.array([-16.0, 0.0, 151.0]))
    assert list(flex_only) == ["flexion"] and flex_only["flexion"].outside_share == 2 / 3
    assert set(PHYSIOLOGICAL_RANGE_DEG) == {"hip", "knee", "ankle"}


def test_a_synthetic_walk_is_never_flagged() -> None:
    an = analyse_recording(walk(0, "clean").recording, FilterSettings.extended())
    for method, joints in an.range_flags.items():
        for joint, per in joints.items():
            for angle, flag in per.items():
                assert flag.outside_share == 0.0, (method, joint, angle, flag)


@pytest.mark.skipif(not nw.available(), reason="the neura-walk recording is not at "
                    f"{nw.neura_dir()} (../shared/data/neura-walk, or $GAITDASH_SHARED)")
def test_the_real_walks_impossible_left_leg_is_flagged_and_the_fixed_one_is_not() -> None:
    """With every magnetometer heading kept, the neura-walk left knee hyperextends to −47°
    and the ankle plantarflexes past −100°: flagged. With the body's headings nothing of
    either leg leaves its range."""
    from app.importers.registry import import_files

    files = sorted((nw.neura_dir() / "imu").glob("*.txt"))
    rec = import_files(files, [f.name for f in files],
                       options={"mapping": nw.DEVICE_SEGMENTS}).recording
    before = analyse_recording(rec, FilterSettings.extended(), body_headings=False)
    flags = before.range_flags["joint_angles"]
    assert flags["left_knee"]["flexion"].outside_share > 0.01
    worst = flags["left_ankle"]["dorsiflexion"].worst_deg
    assert worst is not None and worst < -100.0
    after = analyse_recording(rec, FilterSettings.extended())
    for method, joints in after.range_flags.items():
        for joint, per in joints.items():
            if joint.endswith("knee") or joint.endswith("ankle"):
                assert per["flexion" if "knee" in joint else "dorsiflexion"].outside_share \
                    == 0.0, (method, joint)
