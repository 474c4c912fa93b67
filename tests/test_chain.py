"""Stage 2: sensor-to-segment alignment, the JCS joint angles and their clinical sign table."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.chain import (
    align_chain,
    body_frame,
    joint_angles,
    segment_orientations,
    trajectory_points,
)
from fusion.conventions import FLEXION_SIGN, JOINTS, SEGMENTS, SIDE_SIGN
from fusion.rotations import (
    geodesic_angle,
    quat_about_z,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_to_dcm,
    rotate,
)

RNG = np.random.default_rng(11)
NORTH = np.array([0.0, 1.0, 0.0])


def axis_angle(axis: list[float], deg: float | np.ndarray) -> np.ndarray:
    a = np.radians(np.atleast_1d(deg))[:, None] * np.asarray(axis, float)
    return quat_from_rotvec(a)


def chain_from_angles(body: np.ndarray, angles: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Segment orientations from clinical joint angles (deg, (N,3)), pelvis = body frame."""
    n = len(next(iter(angles.values())))
    segs = {"pelvis": np.tile(body, (n, 1))}
    for j in JOINTS:
        flex, add, rot = np.radians(angles[j.name]).T
        a = FLEXION_SIGN[j.kind] * flex
        b = SIDE_SIGN[j.side] * add
        c = SIDE_SIGN[j.side] * rot
        rel = quat_multiply(quat_multiply(quat_from_rotvec(np.outer(a, [0, 0, 1])),
                                          quat_from_rotvec(np.outer(b, [1, 0, 0]))),
                            quat_from_rotvec(np.outer(c, [0, 1, 0])))
        segs[j.distal] = quat_multiply(segs[j.proximal], rel)
    return segs


def test_body_frame_axes_are_anterior_up_right() -> None:
    r = quat_to_dcm(body_frame(NORTH))
    np.testing.assert_allclose(r[:, 0], NORTH, atol=1e-12)  # X anterior
    np.testing.assert_allclose(r[:, 1], [0, 0, 1], atol=1e-12)  # Y up
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-12)  # Z right: east when facing N


def test_joint_angles_recover_jcs_angles_past_90_degrees_of_flexion() -> None:
    n = 200
    flex = np.linspace(-20, 140, n)  # past 90°: sit-to-stand, stairs
    angles = {j.name: np.stack([flex, 8 * np.sin(flex / 30), -12 * np.cos(flex / 40)], 1)
              for j in JOINTS}
    segs = chain_from_angles(body_frame(NORTH), angles)
    got = joint_angles(segs)
    for name, want in angles.items():
        np.testing.assert_allclose(got[name], want, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("side", ["left", "right"])
def test_clinical_signs_from_physical_motions(side: str) -> None:
    """Build each motion physically (which way the distal end moves) and check the sign."""
    body = body_frame(NORTH)
    right_axis = rotate(body, [0, 0, 1])
    anterior = rotate(body, [1, 0, 0])
    up = np.array([0.0, 0.0, 1.0])
    medial = -right_axis if side == "right" else right_axis

    def rot(axis_earth: np.ndarray, deg: float) -> np.ndarray:
        return quat_from_rotvec(np.radians(deg) * axis_earth)

    def angles(thigh: np.ndarray, shank: np.ndarray, foot: np.ndarray) -> dict[str, np.ndarray]:
        segs = {s: body for s in SEGMENTS}
        segs.update({f"{side}_thigh": thigh, f"{side}_shank": shank, f"{side}_foot": foot})
        return {k: v for k, v in joint_angles(segs).items() if k.startswith(side)}

    def down_end_moves(q: np.ndarray) -> np.ndarray:  # where the segment's distal end goes
        return rotate(q, [0, -1, 0]) - rotate(body, [0, -1, 0])

    # hip flexion: knee goes anterior
    q = quat_multiply(rot(right_axis, 30), body)
    assert down_end_moves(q) @ anterior > 0
    a = angles(q, q, q)
    assert a[f"{side}_hip"][0] == pytest.approx(30)
    # knee flexion: ankle goes posterior relative to the thigh
    shank = quat_multiply(rot(right_axis, -40), body)
    assert down_end_moves(shank) @ anterior < 0
    assert angles(body, shank, shank)[f"{side}_knee"][0] == pytest.approx(40)
    # ankle dorsiflexion: toes go up
    foot = quat_multiply(rot(right_axis, 15), body)
    assert rotate(foot, [1, 0, 0]) @ up > 0
    assert angles(body, body, foot)[f"{side}_ankle"][0] == pytest.approx(15)
    # hip adduction: knee goes medially
    thigh = quat_multiply(rot(anterior, 10 if side == "right" else -10), body)
    assert down_end_moves(thigh) @ medial > 0
    assert angles(thigh, thigh, thigh)[f"{side}_hip"][1] == pytest.approx(10)
    # ankle inversion: the sole turns medially
    foot = quat_multiply(rot(anterior, 10 if side == "right" else -10), body)
    assert rotate(foot, [0, -1, 0]) @ medial > 0
    assert angles(body, body, foot)[f"{side}_ankle"][1] == pytest.approx(10)
    # internal rotation: the anterior surface turns medially
    thigh = quat_multiply(rot(up, 20 if side == "right" else -20), body)
    assert rotate(thigh, [1, 0, 0]) @ medial > 0
    assert angles(thigh, thigh, thigh)[f"{side}_hip"][2] == pytest.approx(20)


def test_alignment_makes_angles_independent_of_mounting_and_of_north() -> None:
    n = 300
    t = np.linspace(0, 3, n)
    angles = {j.name: np.stack([30 * np.sin(2 * t + k), 5 * np.sin(3 * t), 7 * np.cos(t)], 1)
              for k, j in enumerate(JOINTS)}
    for name in angles:
        angles[name][:50] = 0.0  # upright still posture first
    results = []
    for heading in (0.0, 73.0, -140.0):
        body = body_frame(rotate(quat_about_z(np.radians(heading)), NORTH))
        segs = chain_from_angles(body, angles)
        mounts = {s: quat_normalize(RNG.normal(size=4)) for s in SEGMENTS}
        # the pelvis module's +x points anterior (tilted on the sacrum, not turned)
        mounts["pelvis"] = axis_angle([0, 0, 1], 25.0)[0]
        sensors = {s: quat_multiply(segs[s], mounts[s]) for s in SEGMENTS}
        al = align_chain(sensors, (0, 50))
        est = segment_orientations(sensors, al)
        for s in SEGMENTS:
            assert np.degrees(geodesic_angle(est[s], segs[s])).max() < 1e-6
        got = joint_angles(est)
        for name, want in angles.items():
            np.testing.assert_allclose(got[name], want, atol=1e-6)
        results.append(got)
    np.testing.assert_allclose(results[0]["left_knee"], results[2]["left_knee"], atol=1e-6)


def test_walking_direction_refines_a_turned_pelvis_module() -> None:
    """A pelvis module turned 12° on the belt would leak flexion into adduction; the batch
    analysis finds the walking direction from the legs' sagittal swing."""
    n = 2000
    t = np.linspace(0, 10, n)
    angles = {j.name: np.zeros((n, 3)) for j in JOINTS}
    for j in JOINTS:
        if j.kind != "ankle":
            phase = 0.0 if j.side == "right" else np.pi
            angles[j.name][200:, 0] = 30 * np.sin(2 * np.pi * t[200:] + phase) + 20
    body = body_frame(NORTH)
    segs = chain_from_angles(body, angles)
    sensors = dict(segs)
    sensors["pelvis"] = quat_multiply(segs["pelvis"], axis_angle([0, 1, 0], 12.0)[0])
    moving = np.zeros(n, bool)
    moving[200:] = True
    plain = joint_angles(segment_orientations(sensors, align_chain(sensors, (0, 200))))
    refined_al = align_chain(sensors, (0, 200), moving=moving)
    refined = joint_angles(segment_orientations(sensors, refined_al))
    leak_plain = np.abs(plain["right_knee"][:, 1]).max()
    leak_refined = np.abs(refined["right_knee"][:, 1]).max()
    assert leak_plain > 5.0
    assert leak_refined < 0.5
    assert np.degrees(geodesic_angle(refined_al.body_to_earth, body)) < 0.5


def test_eq11_trajectory_point() -> None:
    q = np.array([[1.0, 0, 0, 0], *axis_angle([1, 0, 0], 90.0)])
    p = trajectory_points(q)
    np.testing.assert_allclose(p[0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(p[1], [0, 1, 0], atol=1e-12)  # x-rotation carries −z to +y
