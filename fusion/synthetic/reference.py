"""A DMP-like 6-axis reference orientation per module.

The MPU-6050's Digital Motion Processor fuses gyro and accelerometer only, so its earth
frame has an arbitrary heading that slowly drifts; its tilt is good to a fraction of a degree.
Model::

    q_ref(t) = Rz(δ₀ + δ̇·(t − t₀)) ⊗ Q_tilt(t) ⊗ q_true(t − lag)

with a seeded heading offset δ₀, yaw drift δ̇ (0.5–1 °/min), tilt noise ``Q_tilt`` (an AR(1)
rotation about the earth's horizontal axes, std ≈ 0.3°, τ = 0.5 s) and a lag (paper hardware).
The ``ideal`` profile keeps only the constant heading offset: it is what makes the reference
6-axis, not an error.
"""

from __future__ import annotations

import numpy as np

from fusion.rotations import FloatArray, quat_about_z, quat_from_rotvec, quat_multiply
from fusion.synthetic.hardware import causal_filter
from fusion.synthetic.sensors import ModuleHardware, SensorProfile

__all__ = ["ar1_noise", "dmp_reference"]


def ar1_noise(rng: np.random.Generator, n: int, dt: float, tau: float, std: float,
              width: int) -> FloatArray:
    """Stationary first-order Gauss-Markov noise, shape (n, width)."""
    a = np.exp(-dt / tau)
    lag = int(np.ceil(-np.log(1e-9) * tau / dt)) + 1
    kernel = np.sqrt(1.0 - a * a) * std * a ** np.arange(lag)
    white = rng.standard_normal((n + lag, width))
    return causal_filter(white, kernel)[lag:]


def dmp_reference(q_lagged: FloatArray, t: FloatArray, hwc: ModuleHardware,
                  profile: SensorProfile, rng: np.random.Generator) -> FloatArray:
    """Reference quaternions at times ``t`` from the true orientation at ``t − lag``."""
    yaw = hwc.ref_heading_offset_rad + hwc.ref_yaw_drift_rad_s * (t - t[0])
    q = quat_multiply(quat_about_z(yaw), q_lagged)
    if profile.ref_tilt_noise_deg > 0.0:
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        tilt = ar1_noise(rng, t.size, dt, profile.ref_tilt_tau_s,
                         np.deg2rad(profile.ref_tilt_noise_deg), 2)
        rv = np.concatenate([tilt, np.zeros((t.size, 1))], axis=-1)
        q = quat_multiply(quat_multiply(quat_about_z(yaw), quat_from_rotvec(rv)), q_lagged)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)
