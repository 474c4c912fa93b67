"""Vectorised rotation algebra: the one place quaternion conventions live.

Conventions (see ARCHITECTURE.md, "Frames"):
- quaternions are scalar-first ``[w, x, y, z]`` and map **sensor → earth**:
  ``v_earth = q ⊗ [0, v_sensor] ⊗ q*``;
- the earth frame is ENU: x east, y magnetic north, z up;
- a DCM is the matrix of the same rotation, ``v_earth = DCM @ v_sensor`` (paper Eq. 8 in its
  compact form; the paper's printed expanded matrix is this matrix's transpose).

Every function accepts arrays of any leading shape ``(..., 4)`` / ``(..., 3)`` / ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "FloatArray",
    "dcm_to_quat",
    "euler_zxy_from_dcm",
    "euler_zyx",
    "geodesic_angle",
    "heading_rotation",
    "quat_about_z",
    "quat_conjugate",
    "quat_from_acc_mag",
    "quat_from_rotvec",
    "quat_multiply",
    "quat_normalize",
    "quat_to_dcm",
    "quat_to_rotvec",
    "relative_orientation",
    "rotate",
    "wrap_angle",
]


def _as_float(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=np.float64)


def quat_multiply(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Hamilton product ``p ⊗ q`` (apply ``q`` first, then ``p``)."""
    p, q = _as_float(p), _as_float(q)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> FloatArray:
    """Conjugate ``q*``: the inverse rotation of a unit quaternion."""
    out = _as_float(q).copy()
    out[..., 1:] *= -1.0
    return out


def quat_normalize(q: ArrayLike) -> FloatArray:
    """Unit quaternion with a non-negative scalar part (one representative of ±q)."""
    q = _as_float(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    out = q / np.where(n > 0.0, n, 1.0)
    return np.where(out[..., :1] < 0.0, -out, out)


def relative_orientation(q_ref: ArrayLike, q_moving: ArrayLike) -> FloatArray:
    """Paper Eq. 9, ``q_rm = q_r* ⊗ q_m``: the moving segment expressed in the reference one.

    Equals ``DCM_rᵀ · DCM_m``. (The paper's printed expansion has ``+q2r·q4m`` in row 4 where
    the product gives ``−q2r·q3m``; this function is the product itself.)
    """
    return quat_multiply(quat_conjugate(q_ref), q_moving)


def quat_to_dcm(q: ArrayLike) -> FloatArray:
    """DCM (sensor → earth) from a unit quaternion: ``(q0² − q'q)·I + 2qq' + 2q0[q×]`` (Eq. 8)."""
    q = _as_float(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = ww + xx - yy - zz
    r[..., 0, 1] = 2.0 * (xy - wz)
    r[..., 0, 2] = 2.0 * (xz + wy)
    r[..., 1, 0] = 2.0 * (xy + wz)
    r[..., 1, 1] = ww - xx + yy - zz
    r[..., 1, 2] = 2.0 * (yz - wx)
    r[..., 2, 0] = 2.0 * (xz - wy)
    r[..., 2, 1] = 2.0 * (yz + wx)
    r[..., 2, 2] = ww - xx - yy + zz
    return r


def dcm_to_quat(r: ArrayLike) -> FloatArray:
    """Unit quaternion (w ≥ 0) from a rotation matrix, by Shepperd's stable branch choice."""
    r = _as_float(r)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    trace = m00 + m11 + m22
    cands = np.stack(
        [
            np.stack([1.0 + trace, r[..., 2, 1] - r[..., 1, 2],
                      r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1),
            np.stack([r[..., 2, 1] - r[..., 1, 2], 1.0 + m00 - m11 - m22,
                      r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0]], -1),
            np.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0],
                      1.0 - m00 + m11 - m22, r[..., 1, 2] + r[..., 2, 1]], -1),
            np.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0],
                      r[..., 1, 2] + r[..., 2, 1], 1.0 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    pick = np.argmax(np.stack([trace, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cands, pick[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def rotate(q: ArrayLike, v: ArrayLike) -> FloatArray:
    """Rotate vectors by ``q``: sensor-frame ``v`` → earth frame (``DCM @ v``)."""
    q, v = _as_float(q), _as_float(v)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_from_rotvec(rv: ArrayLike) -> FloatArray:
    """Exponential map: rotation vector (rad, axis·angle) → unit quaternion."""
    rv = _as_float(rv)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(h)/angle with its Taylor series near zero
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0),
                 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half), rv * k], axis=-1)


def quat_to_rotvec(q: ArrayLike) -> FloatArray:
    """Logarithm map: unit quaternion → rotation vector with angle in [0, π]."""
    q = quat_normalize(q)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return q[..., 1:] * k


def quat_about_z(angle_rad: ArrayLike) -> FloatArray:
    """Rotation about the earth's vertical (a heading change)."""
    a = _as_float(angle_rad)
    z = np.zeros_like(a)
    return np.stack([np.cos(a / 2), z, z, np.sin(a / 2)], axis=-1)


def geodesic_angle(p: ArrayLike, q: ArrayLike) -> FloatArray:
    """Angle (rad) of the rotation between two orientations, in [0, π]; robust near 0."""
    d = quat_multiply(quat_conjugate(p), q)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def heading_rotation(q_from: ArrayLike, q_to: ArrayLike) -> FloatArray:
    """Heading angle δ (rad) of the earth-frame rotation ``Rz(δ)`` closest to ``q_to ⊗ q_from*``.

    Used to align a 6-axis reference (arbitrary heading) onto a 9-axis estimate.
    """
    d = quat_multiply(_as_float(q_to), quat_conjugate(q_from))
    return 2.0 * np.arctan2(d[..., 3], d[..., 0])


def wrap_angle(a: ArrayLike, *, degrees: bool = False) -> FloatArray:
    """Wrap angles to (−180°, 180°] (or (−π, π])."""
    a = _as_float(a)
    half = 180.0 if degrees else np.pi
    out = half - np.mod(half - a, 2.0 * half)
    return out


def euler_zyx(q: ArrayLike) -> FloatArray:
    """Paper Eq. 10: intrinsic Z-Y-X Euler angles ``[α roll (x), φ pitch (y), θ yaw (z)]``, rad.

    ``DCM = Rz(θ)·Ry(φ)·Rx(α)``. Pitch is ``arcsin`` (the paper prints ``arctan``); its argument
    is clipped so gimbal-lock inputs give ±90° rather than NaN.
    """
    q = _as_float(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_zxy_from_dcm(r: ArrayLike) -> FloatArray:
    """Intrinsic Z-X-Y angles ``[a (z), b (x'), c (y'')]`` of ``R = Rz(a)·Rx(b)·Ry(c)``, rad.

    The joint-coordinate-system sequence (Grood & Suntay; ISB): flexion about the proximal
    mediolateral axis, then the floating axis, then the distal long axis. Singular only at
    ``b = ±90°`` (ab/adduction), never at large flexion.
    """
    r = _as_float(r)
    b = np.arcsin(np.clip(r[..., 2, 1], -1.0, 1.0))
    a = np.arctan2(-r[..., 0, 1], r[..., 1, 1])
    c = np.arctan2(-r[..., 2, 0], r[..., 2, 2])
    return np.stack([a, b, c], axis=-1)


def quat_from_acc_mag(acc: ArrayLike, mag: ArrayLike | None = None) -> FloatArray:
    """Orientation (sensor → ENU) whose earth 'up' matches a still accelerometer and whose
    north is the horizontal part of the magnetometer; without ``mag`` the heading is the one
    that keeps the sensor's x axis (or y, if x is vertical) pointing east-most.

    A still accelerometer reads the reaction to gravity, i.e. the earth's *up* in sensor axes.
    """
    acc = _as_float(acc)
    up = acc / np.linalg.norm(acc, axis=-1, keepdims=True)
    if mag is not None:
        ref = _as_float(mag)
    else:
        ref = np.broadcast_to(np.array([0.0, 1.0, 0.0]), up.shape).copy()
        near = np.abs(np.sum(ref * up, axis=-1)) > 0.9
        ref[near] = np.array([1.0, 0.0, 0.0])
    east = np.cross(ref, up)
    east /= np.linalg.norm(east, axis=-1, keepdims=True)
    north = np.cross(up, east)
    # Rows of sensor→earth DCM are the earth axes expressed in sensor coordinates.
    r = np.stack([east, north, up], axis=-2)
    return dcm_to_quat(r)
