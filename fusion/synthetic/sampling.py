"""From an analytic pose to what an ideal IMU would sense, by tiny-step finite differences.

A pose function maps times to, per module key, the sensor orientation (sensor → ENU) and
the sensor-site position (ENU, m). The ideal gyro is the body-frame angular velocity
``ω = 2·log(q(t−h)* ⊗ q(t+h)) / (2h)`` (centred, O(h²)); the ideal accelerometer is the
specific force ``f = Rᵀ(p̈ + g·up)`` with ``p̈`` by the centred second difference. With
``h = 1e-4 s`` both errors are far below any sensor noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fusion.conventions import GRAVITY_M_S2
from fusion.rotations import FloatArray, quat_conjugate, quat_multiply, quat_to_rotvec, rotate

__all__ = ["DIFF_STEP_S", "PoseFn", "SampledMotion", "orientation_increments", "sample_motion"]

DIFF_STEP_S = 1e-4

#: times (N,) → {key: (quaternion (N,4), position (N,3))}
PoseFn = Callable[[FloatArray], dict[str, tuple[FloatArray, FloatArray]]]


@dataclass(frozen=True)
class SampledMotion:
    """Exact kinematics of one sensor at the sample times."""

    quat: FloatArray      # (N, 4) sensor → ENU
    gyr_rad_s: FloatArray  # (N, 3) angular velocity, sensor axes
    acc_m_s2: FloatArray   # (N, 3) specific force, sensor axes
    position_m: FloatArray  # (N, 3) sensor site, ENU


def sample_motion(pose: PoseFn, t: FloatArray, h: float = DIFF_STEP_S) -> dict[str, SampledMotion]:
    """Evaluate ``pose`` at t and t ± h in one vectorised call and differentiate."""
    n = t.size
    poses = pose(np.concatenate([t - h, t, t + h]))
    out: dict[str, SampledMotion] = {}
    g = np.array([0.0, 0.0, GRAVITY_M_S2])
    for key, (q, p) in poses.items():
        qm, q0, qp = q[:n], q[n:2 * n], q[2 * n:]
        pm, p0, pp = p[:n], p[n:2 * n], p[2 * n:]
        omega = quat_to_rotvec(quat_multiply(quat_conjugate(qm), qp)) / (2.0 * h)
        acc = (pp - 2.0 * p0 + pm) / (h * h)
        force = rotate(quat_conjugate(q0), acc + g)
        out[key] = SampledMotion(quat=q0, gyr_rad_s=omega, acc_m_s2=force, position_m=p0)
    return out


def orientation_increments(quat: FloatArray, quat_before_first: FloatArray) -> FloatArray:
    """Exact rotation vectors ``log(q[k−1]* ⊗ q[k])`` of each interval ending at sample k."""
    prev = np.concatenate([quat_before_first[None], quat[:-1]], axis=0)
    return quat_to_rotvec(quat_multiply(quat_conjugate(prev), quat))
