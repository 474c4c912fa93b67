"""A module without a gyroscope whose file carries a vendor orientation (the OpenSense example:
acc + the Xsens filter's matrix) still has everything stage 2 needs: that orientation.

Stage 1 is not applicable there (nothing to fuse); the orientation is taken as recorded and its
angular rate, differentiated from it, stands in for the gyro where stage 2 looks at motion
(rest detection, the flexion axes' signs, the hinge knee). The rate of two consecutive
orientations ``q_{k−1}``, ``q_k`` is the body-frame rotation vector of ``q_{k−1}* ⊗ q_k`` over
the interval — exact for a rotation at constant rate between the samples.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fusion.estimate import ModuleEstimate
from fusion.filter import FilterDiagnostics
from fusion.recording import ModuleSignals
from fusion.rest import initial_still_period
from fusion.rotations import FloatArray, quat_conjugate, quat_multiply, quat_to_rotvec

__all__ = ["rates_from_orientation", "vendor_estimate"]


def rates_from_orientation(q: FloatArray, time_s: FloatArray
                           ) -> tuple[FloatArray, np.ndarray]:
    """Body-frame angular rate (rad/s, (N,3)) of a sensor → earth orientation series and its
    validity (both neighbours finite); the first sample repeats the second's rate."""
    q = np.asarray(q, dtype=np.float64)
    n = q.shape[0]
    rate = np.zeros((n, 3))
    ok = np.zeros(n, dtype=bool)
    if n < 2:
        return rate, ok
    dq = quat_multiply(quat_conjugate(q[:-1]), q[1:])
    dq = np.where(dq[:, :1] < 0.0, -dq, dq)  # the short way round
    dt = np.diff(np.asarray(time_s, dtype=np.float64))
    good = np.all(np.isfinite(dq), axis=1) & (dt > 0)
    rv = np.zeros((n - 1, 3))
    rv[good] = quat_to_rotvec(dq[good]) / dt[good, None]
    rate[1:], ok[1:] = rv, good
    rate[0], ok[0] = rate[1], ok[1]
    return rate, ok


def vendor_estimate(sig: ModuleSignals) -> tuple[ModuleEstimate, ModuleSignals]:
    """The module's recorded vendor orientation as its estimate, and its signals with the
    differentiated rate in place of the missing gyro (for stage 2 only).

    Raises:
        ValueError: the module has no vendor orientation.
    """
    if sig.ref_quat is None:
        raise ValueError(f"{sig.module}: neither a gyroscope nor a vendor orientation")
    valid = np.all(np.isfinite(sig.ref_quat), axis=1)
    if sig.ref_valid is not None:
        valid &= sig.ref_valid
    q = np.where(valid[:, None], sig.ref_quat, np.nan)
    gyr, g_ok = rates_from_orientation(q, sig.time_s)
    derived = replace(sig, gyr_rad_s=gyr, gyr_valid=g_ok & valid)
    acc = sig.specific_force()
    still = None
    if acc is not None and sig.n_samples > 1:
        still = initial_still_period(gyr, acc, sig.time_s, gyr_valid=derived.gyr_valid,
                                     acc_valid=sig.acc_valid)
    est = ModuleEstimate(quat=q, diagnostics=FilterDiagnostics(np.zeros(sig.n_samples,
                                                                        dtype=np.uint8)),
                         still=still, gyro_offset_rad_s=np.zeros(3))
    return est, derived
