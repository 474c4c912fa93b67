"""Rotation algebra against SciPy's Rotation, identities, and the paper's printed errata."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from fusion.rotations import (
    dcm_to_quat,
    euler_zxy_from_dcm,
    euler_zyx,
    geodesic_angle,
    quat_conjugate,
    quat_from_acc_mag,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_to_dcm,
    quat_to_rotvec,
    relative_orientation,
    rotate,
    wrap_angle,
)

RNG = np.random.default_rng(20261213)
Q = quat_normalize(RNG.normal(size=(10_000, 4)))
SCIPY = Rotation.from_quat(Q[:, [1, 2, 3, 0]])  # SciPy is scalar-last

quats = arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(quat_normalize)


def test_dcm_matches_scipy_and_is_orthonormal() -> None:
    r = quat_to_dcm(Q)
    np.testing.assert_allclose(r, SCIPY.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


def test_dcm_is_eq8_compact_form_not_its_printed_transpose() -> None:
    """Eq. 8 compact: (q0² − q'q)·I + 2qq' + 2q0[q×]; the printed expanded matrix is its
    transpose (with a typo in row 3, col 1: 2(q1q3 + q0q3) should be 2(q1q3 + q0q2))."""
    for q in Q[:50]:
        q0, v = q[0], q[1:]
        skew = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        compact = (q0**2 - v @ v) * np.eye(3) + 2 * np.outer(v, v) + 2 * q0 * skew
        np.testing.assert_allclose(quat_to_dcm(q), compact, atol=1e-12)
        q0, q1, q2, q3 = q
        printed_fixed = np.array([
            [q0**2 + q1**2 - q2**2 - q3**2, 2 * (q1 * q2 + q0 * q3), 2 * (q1 * q3 - q0 * q2)],
            [2 * (q1 * q2 - q0 * q3), q0**2 - q1**2 + q2**2 - q3**2, 2 * (q2 * q3 + q0 * q1)],
            [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1), q0**2 - q1**2 - q2**2 + q3**2],
        ])
        np.testing.assert_allclose(quat_to_dcm(q), printed_fixed.T, atol=1e-12)


def test_dcm_maps_sensor_to_earth() -> None:
    v = RNG.normal(size=(len(Q), 3))
    np.testing.assert_allclose(rotate(Q, v), SCIPY.apply(v), atol=1e-12)
    np.testing.assert_allclose(rotate(Q, v), np.einsum("nij,nj->ni", quat_to_dcm(Q), v),
                               atol=1e-12)


def test_eq2_up_in_sensor_axes_is_what_a_still_accelerometer_reads() -> None:
    """[0,0,1]·DCM (row vector times DCM) = DCMᵀ·e_z = earth up in sensor axes."""
    up_sensor = np.einsum("i,nij->nj", np.array([0.0, 0.0, 1.0]), quat_to_dcm(Q))
    np.testing.assert_allclose(up_sensor, SCIPY.inv().apply([0.0, 0.0, 1.0]), atol=1e-12)


def test_quaternion_dcm_round_trip() -> None:
    back = dcm_to_quat(quat_to_dcm(Q))
    np.testing.assert_allclose(geodesic_angle(back, Q), 0.0, atol=1e-7)
    np.testing.assert_allclose(back, Q, atol=1e-12)  # both canonical w ≥ 0


def test_product_matches_scipy_composition() -> None:
    p = quat_normalize(RNG.normal(size=Q.shape))
    prod = quat_multiply(p, Q)
    expected = (Rotation.from_quat(p[:, [1, 2, 3, 0]]) * SCIPY).as_matrix()
    np.testing.assert_allclose(quat_to_dcm(prod), expected, atol=1e-12)


def test_eq9_relative_orientation_equals_dcm_product_and_fixes_printed_row4() -> None:
    qr = quat_normalize(RNG.normal(size=(500, 4)))
    qm = quat_normalize(RNG.normal(size=(500, 4)))
    rel = relative_orientation(qr, qm)
    np.testing.assert_allclose(quat_to_dcm(rel),
                               np.swapaxes(quat_to_dcm(qr), -1, -2) @ quat_to_dcm(qm),
                               atol=1e-12)
    # the printed expansion (1-based q1..q4 = w,x,y,z), row 4 with the corrected last term
    r1, r2, r3, r4 = qr.T
    m1, m2, m3, m4 = qm.T
    row4_fixed = -r4 * m1 + r1 * m4 + r3 * m2 - r2 * m3
    row4_printed = -r4 * m1 + r1 * m4 + r3 * m2 + r2 * m4
    np.testing.assert_allclose(rel[:, 3], row4_fixed, atol=1e-12)
    assert np.max(np.abs(rel[:, 3] - row4_printed)) > 0.1
    np.testing.assert_allclose(rel[:, 0], r1 * m1 + r2 * m2 + r3 * m3 + r4 * m4, atol=1e-12)
    np.testing.assert_allclose(rel[:, 1], r1 * m2 - r2 * m1 - r3 * m4 + r4 * m3, atol=1e-12)
    np.testing.assert_allclose(rel[:, 2], -r3 * m1 + r1 * m3 - r4 * m2 + r2 * m4, atol=1e-12)


def test_euler_eq10_matches_scipy_intrinsic_zyx() -> None:
    e = euler_zyx(Q)
    np.testing.assert_allclose(e[:, ::-1], SCIPY.as_euler("ZYX"), atol=1e-9)


def test_euler_eq10_pitch_is_arcsin_not_arctan() -> None:
    q = Rotation.from_euler("ZYX", [0.3, 1.2, -0.4]).as_quat()[[3, 0, 1, 2]]
    assert euler_zyx(q)[1] == pytest.approx(1.2, abs=1e-12)  # arctan(2(q0q2−q3q1)) ≠ 1.2
    w, x, y, z = q
    assert abs(np.arctan(2 * (w * y - z * x)) - 1.2) > 0.1


def test_gimbal_lock_inputs_give_finite_angles() -> None:
    for pitch in (np.pi / 2, -np.pi / 2):
        q = Rotation.from_euler("ZYX", [0.7, pitch, 0.2]).as_quat()[[3, 0, 1, 2]]
        q = q * (1 + 1e-15)  # a hair off unit norm pushes arcsin's argument past ±1
        e = euler_zyx(q)
        assert np.all(np.isfinite(e))
        assert abs(e[1]) == pytest.approx(np.pi / 2, abs=1e-6)
        r = quat_to_dcm(Rotation.from_euler("ZXY", [0.7, pitch, 0.2]).as_quat()[[3, 0, 1, 2]])
        assert np.all(np.isfinite(euler_zxy_from_dcm(r * (1 + 1e-15))))


def test_jcs_zxy_decomposition_matches_scipy() -> None:
    np.testing.assert_allclose(euler_zxy_from_dcm(SCIPY.as_matrix()), SCIPY.as_euler("ZXY"),
                               atol=1e-9)


def test_exponential_and_logarithm_maps() -> None:
    rv = RNG.normal(size=(1000, 3))
    np.testing.assert_allclose(quat_to_dcm(quat_from_rotvec(rv)),
                               Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(quat_to_rotvec(Q), SCIPY.as_rotvec(), atol=1e-9)
    tiny = np.array([[1e-10, -2e-10, 3e-11]])
    np.testing.assert_allclose(quat_to_rotvec(quat_from_rotvec(tiny)), tiny, rtol=1e-6)


def test_initial_orientation_from_accelerometer_and_magnetometer() -> None:
    field = np.array([0.0, 20.0, -42.0])  # ENU, dipping down
    acc = rotate(quat_conjugate(Q), [0.0, 0.0, 9.81])
    mag = rotate(quat_conjugate(Q), field)
    np.testing.assert_allclose(geodesic_angle(quat_from_acc_mag(acc, mag), Q), 0, atol=1e-7)


def test_wrap_angle_range() -> None:
    a = np.array([-540.0, -180.0, -179.0, 0.0, 180.0, 181.0, 360.0, 539.0])
    w = wrap_angle(a, degrees=True)
    assert np.all((w > -180) & (w <= 180))
    np.testing.assert_allclose(np.mod(w - a, 360.0), 0.0, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(quats, quats, quats)
def test_product_properties(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(quat_multiply(a, identity), a, atol=1e-12)
    np.testing.assert_allclose(quat_normalize(quat_multiply(a, quat_conjugate(a))), identity,
                               atol=1e-12)
    np.testing.assert_allclose(quat_multiply(quat_multiply(a, b), c),
                               quat_multiply(a, quat_multiply(b, c)), atol=1e-12)
    assert geodesic_angle(a, b) == pytest.approx(geodesic_angle(b, a), abs=1e-12)
