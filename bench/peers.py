"""Peer orientation filters behind one signature, every output as [w, x, y, z] sensor → ENU.

Each peer takes ``(gyr rad/s, acc m/s², mag any unit or None, rate_hz)`` and returns (N, 4).
Frame facts (verified against BROAD's optical truth on still stretches, see
``tests/test_bench_smoke.py``):

- ``vqf`` (C++): ENU natively, [w, x, y, z], sensor → earth. No conversion.
- ``imufusion`` 1.3.3 (C): [w, x, y, z], sensor → earth; gyro in °/s, accelerometer in g.
  The ``AhrsSettings(convention=...)`` constructor argument is silently ignored (the settings
  stay NWU: x north, y west, z up), so the output is NWU; ENU = Rz(+90°) ⊗ NWU. (Assigning
  ``settings.convention = CONVENTION_ENU`` afterwards does switch it — we keep NWU and convert,
  and the smoke test checks the two agree.)
- ``ahrs`` 0.4 Madgwick (numpy): NWU — its magnetic reference is ``[bx, 0, bz]`` (north on
  x), gravity on +z, and its MARG start (``ecompass(frame='NED')``, whose rows are north,
  west, up) is NWU too. ENU = Rz(+90°) ⊗ NWU.
- ``ahrs`` 0.4 Mahony (numpy): ENU — its magnetic reference is ``[0, by, bz]`` (north on y)
  and its start is ``am2q(frame='ENU')``. No conversion. Run with Ki ≈ 0 (ahrs refuses an
  exact 0): that reproduces the README's 7.11 / 13.12; its default Ki = 0.3 gives
  22.45 / 56.10 on BROAD (the bias integrator winds up during fast motion and magnets).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from bench._common import as_float64
from fusion.rotations import FloatArray, quat_about_z, quat_multiply, quat_normalize

Peer = Callable[[FloatArray, FloatArray, FloatArray | None, float], FloatArray]

_STANDARD_GRAVITY = 9.80665
#: Rotation taking NWU earth coordinates to ENU: v_enu = Rz(+90°) v_nwu.
Q_NWU_TO_ENU: FloatArray = quat_about_z(np.pi / 2)


def nwu_to_enu(q_nwu: FloatArray) -> FloatArray:
    """Sensor → NWU quaternions to sensor → ENU: ``Rz(90°) ⊗ q``."""
    return quat_normalize(quat_multiply(Q_NWU_TO_ENU, q_nwu))


def vqf_online(gyr: FloatArray, acc: FloatArray, mag: FloatArray | None,
               rate_hz: float, **params: Any) -> FloatArray:
    """VQF (C++ batch update), default parameters unless ``params`` (VQF's keyword names,
    e.g. ``magDistRejectionEnabled=False``) say otherwise."""
    from vqf import VQF

    g, a = as_float64(gyr, acc)
    m = None if mag is None else as_float64(mag)[0]
    out = VQF(1.0 / rate_hz, **params).updateBatch(g, a, m)
    return np.asarray(out["quat6D" if mag is None else "quat9D"])


def vqf_basic(gyr: FloatArray, acc: FloatArray, mag: FloatArray | None,
              rate_hz: float) -> FloatArray:
    """BasicVQF (C++ batch update): no rest / bias / disturbance logic."""
    from vqf import BasicVQF

    g, a = as_float64(gyr, acc)
    out = BasicVQF(1.0 / rate_hz).updateBatch(g, a, None if mag is None else as_float64(mag)[0])
    return np.asarray(out["quat6D" if mag is None else "quat9D"])


def vqf_offline(gyr: FloatArray, acc: FloatArray, mag: FloatArray | None,
                rate_hz: float) -> FloatArray:
    """Offline (acausal) VQF, default parameters."""
    from vqf import offlineVQF

    g, a = as_float64(gyr, acc)
    out = offlineVQF(g, a, None if mag is None else as_float64(mag)[0], 1.0 / rate_hz)
    return np.asarray(out["quat6D" if mag is None else "quat9D"])


def imufusion_ahrs(gyr: FloatArray, acc: FloatArray, mag: FloatArray | None,
                   rate_hz: float) -> FloatArray:
    """x-io Fusion AHRS, default settings at the true rate; a Python loop over its C update."""
    import imufusion

    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(sample_rate=rate_hz))
    ahrs.set_sample_period(1.0 / rate_hz)
    g_dps = np.degrees(as_float64(gyr)[0])
    a_g = as_float64(acc)[0] / _STANDARD_GRAVITY
    q = np.empty((g_dps.shape[0], 4))
    if mag is None:
        for i in range(q.shape[0]):
            ahrs.update_no_magnetometer(g_dps[i], a_g[i])
            q[i] = ahrs.get_quaternion()
    else:
        m = as_float64(mag)[0]
        for i in range(q.shape[0]):
            ahrs.update(g_dps[i], a_g[i], m[i])
            q[i] = ahrs.get_quaternion()
    return nwu_to_enu(q)


def ahrs_madgwick(gyr: FloatArray, acc: FloatArray, mag: FloatArray | None,
                  rate_hz: float, gain: float = 0.1) -> FloatArray:
    """ahrs.filters.Madgwick, β = ``gain`` (numpy, per-sample Python loop)."""
    from ahrs.filters import Madgwick

    g, a = as_float64(gyr, acc)
    m = None if mag is None else as_float64(mag)[0]
    return nwu_to_enu(Madgwick(gyr=g, acc=a, mag=m, frequency=rate_hz, gain=gain).Q)


def ahrs_mahony(gyr: FloatArray, acc: FloatArray, mag: FloatArray | None,
                rate_hz: float, k_p: float = 1.0, k_i: float = 1e-9) -> FloatArray:
    """ahrs.filters.Mahony, Kp = ``k_p``, Ki = ``k_i`` (≈ 0; numpy, per-sample Python loop)."""
    from ahrs.filters import Mahony

    g, a = as_float64(gyr, acc)
    m = None if mag is None else as_float64(mag)[0]
    return quat_normalize(Mahony(gyr=g, acc=a, mag=m, frequency=rate_hz, k_P=k_p,
                                 k_I=k_i).Q)


#: Name → peer, in table order.
PEERS: dict[str, Peer] = {
    "vqf": vqf_online,
    "vqf_offline": vqf_offline,
    "madgwick": ahrs_madgwick,
    "mahony": ahrs_mahony,
    "imufusion": imufusion_ahrs,
}
#: Human-readable row labels.
PEER_LABELS: dict[str, str] = {
    "vqf": "VQF 9D (defaults, C++)",
    "vqf_offline": "offline VQF 9D (C++)",
    "madgwick": "ahrs Madgwick β=0.1",
    "mahony": "ahrs Mahony Kp=1 Ki=0",
    "imufusion": "imufusion Ahrs (defaults)",
}
