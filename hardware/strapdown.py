"""Strapdown integration, as the suit's firmware does it between radio frames.

The device samples at 200 Hz but the radio carries ≈ 40 frames/s (``PROTOCOL.md``). Instead of
decimating the gyro, each frame carries the orientation increment Δθ (rotation vector of the
composed 200 Hz rotations) and the velocity increment Δv (specific force integrated over the
interval, expressed in the sensor axes at the interval's end), so the PC can integrate the live
stream exactly.
"""

from __future__ import annotations

import numpy as np

from fusion.rotations import (
    FloatArray,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_to_rotvec,
    rotate,
)

__all__ = ["strapdown_increments"]


def strapdown_increments(gyr_rad_s: FloatArray, acc_m_s2: FloatArray, dt_s: float,
                         divider: int) -> tuple[FloatArray, FloatArray]:
    """Δθ (rad) and Δv (m/s) per group of ``divider`` samples: (N // divider, 3) each.

    Frame j covers samples ``j·k … j·k + k − 1`` (the interval ending at its last sample).
    Rotation over each 200 Hz step: the trapezoid mean of the step's end rates (the first
    sample of the whole series uses its own rate), composed exactly with quaternions.
    """
    k = int(divider)
    n = (gyr_rad_s.shape[0] // k) * k
    gyr = np.asarray(gyr_rad_s[:n], dtype=np.float64)
    acc = np.asarray(acc_m_s2[:n], dtype=np.float64)
    prev = np.concatenate([gyr[:1], gyr[:-1]])
    step_q = quat_from_rotvec(0.5 * (gyr + prev) * dt_s).reshape(-1, k, 4)
    acc_g = acc.reshape(-1, k, 3)
    frames = step_q.shape[0]
    # compose within each frame; q_end_from_i: rotation from sample i's axes to the end axes
    total = np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1))
    for i in range(k):
        total = quat_multiply(total, step_q[:, i])
    delta_v = np.zeros((frames, 3))
    after = np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1))  # rotation of steps i+1 … k−1
    for i in range(k - 1, -1, -1):
        # specific force of sample i, expressed in the end-of-interval sensor axes
        delta_v += rotate(quat_conjugate(after), acc_g[:, i]) * dt_s
        after = quat_multiply(step_q[:, i], after)
    return quat_to_rotvec(total), delta_v
