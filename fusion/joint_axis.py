"""Knee flexion from the body, not the room: hinge-joint constraints instead of the magnetometer.

Seel, Raisch & Schauer, "IMU-based joint angle measurement for gait analysis", Sensors 2014,
14(4):6891–6909. Two modules on either side of a hinge (thigh: 1, shank: 2) see the same
rotation apart from the rotation about the hinge axis, so:

1. **Axis** (paper section 3.1): the angular rates perpendicular to the axis have equal norms,
   ``‖g1 × j1‖ = ‖g2 × j2‖`` at every sample. ``j1`` (thigh sensor axes) and ``j2`` (shank
   sensor axes) minimise ``Σ (‖g1×j1‖ − ‖g2×j2‖)²`` — Levenberg–Marquardt over two spherical
   angles per axis (a chart centred on the rates' principal axis, so it never sits on a pole).
2. **Position** (section 3.2): the joint centre's acceleration, seen from either module,
   ``a − Γ_g(o)`` with ``Γ_g(o) = g × (g × o) + ġ × o``, has equal norms; ``o1``/``o2`` (m,
   sensor axes) are only defined up to a shift along the axis, fixed by moving both to the
   point of the axis nearest the two sensors.
3. **Angle** (section 4): the gyro angle ``∫ (g1·j1 − g2·j2) dt`` has no drift-free zero;
   the angle between the joint-centre accelerations projected onto the planes ⟂ ``j1``/``j2``
   has one but is noisy under impacts. A complementary filter keeps the gyro's shape and the
   accelerometer's long-term level.

Nothing here needs a magnetometer or a heading, so a steel object by the shank cannot turn
the knee. The angle is flexion about the identified axis up to a constant; its zero is set to
the upright still posture (as the JCS angles of :mod:`fusion.chain` are after calibration).

Signs: the cost is blind to the sign of either axis. The two are paired so that ``g1·j1`` and
``g2·j2`` correlate positively (in walking the thigh and the shank swing forward and back
together), then both flipped if needed so that flexion's large excursion is positive (gait
flexes the knee ~60°, never extends it more than a few degrees past standing): the project's
convention (:mod:`fusion.conventions`, knee flexion positive, axis pointing right).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Final

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from fusion.conventions import KNEE_CHAINS
from fusion.gaps import find_gaps
from fusion.recording import ModuleSignals, Recording
from fusion.rest import gyro_offset, initial_still_period
from fusion.rotations import FloatArray, wrap_angle
from fusion.settings import BRIDGE_MAX_S

__all__ = [
    "DEFAULT_SATURATED_TAU_S",
    "DEFAULT_TAU_S",
    "HingeAxes",
    "HingeFlexion",
    "HingeFlexionTracker",
    "JointPosition",
    "constraint_knee_flexion",
    "hinge_flexion",
    "identify_hinge_axes",
    "identify_joint_position",
]

BoolArray = NDArray[np.bool_]
#: x → (residuals (N,), Jacobian (N, P)) of a least-squares problem.
_ResidualFn = Callable[[FloatArray], tuple[FloatArray, FloatArray]]

#: Complementary-filter time constant (s): how long the gyro angle is trusted before the
#: accelerometer angle pulls it back. Shorter follows impact noise; longer lets gyro bias
#: and saturation errors linger. 0 is not allowed (λ = Δt/τ is capped at 0.5). Recommended
#: 0.5–2 s at 50–200 Hz (the paper's λ = 0.01 at 50 Hz is τ = 2 s).
DEFAULT_TAU_S: Final = 1.0
#: The time constant (s) while either gyro is invalid (a ±250 °/s chip clips the shank's
#: swing): the clipped rate is too small, so the accelerometer angle leads. Recommended
#: 0.05–0.2 s; equal to ``tau_s`` to treat clipped samples like any other.
DEFAULT_SATURATED_TAU_S: Final = 0.1
#: Samples whose rate norm (either module) is below this carry no axis information (rad/s).
MIN_RATE_RAD_S: Final = 0.2
#: Identification uses at most this many samples, evenly spread (cost bounded on long files).
MAX_SAMPLES: Final = 4000
#: A projected acceleration shorter than this (m/s²) has no reliable direction.
MIN_PROJECTED_ACC_M_S2: Final = 1.0


@dataclass(frozen=True)
class HingeAxes:
    """Unit hinge axis in the proximal (``j1``) and distal (``j2``) sensor frames."""

    j1: FloatArray
    j2: FloatArray
    rms_residual_rad_s: float
    iterations: int
    samples: int


@dataclass(frozen=True)
class JointPosition:
    """Joint centre (m) in the proximal (``o1``) and distal (``o2``) sensor frames."""

    o1_m: FloatArray
    o2_m: FloatArray
    rms_residual_m_s2: float


@dataclass(frozen=True)
class HingeFlexion:
    """Flexion about the identified hinge (deg, zero at the still posture) and its inputs."""

    flexion_deg: FloatArray
    axes: HingeAxes
    position: JointPosition
    zeroed_at_still: bool


# ------------------------------------------------------------------------- small helpers

def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.linalg.norm(v), dtype=np.float64)


def _chart(centre: FloatArray) -> FloatArray:
    """Orthonormal basis whose first column is ``centre``: spherical angles (0, 0) = centre."""
    c = _unit(centre)
    helper = np.eye(3)[int(np.argmin(np.abs(c)))]
    b = _unit(np.cross(c, helper))
    return np.stack([c, b, np.cross(c, b)], axis=1)


def _sph(basis: FloatArray, phi: float, theta: float) -> tuple[FloatArray, FloatArray,
                                                                FloatArray]:
    """Axis at latitude ``phi``, longitude ``theta`` of the chart, and its two derivatives."""
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    j = basis @ np.array([cp * ct, cp * st, sp])
    dphi = basis @ np.array([-sp * ct, -sp * st, cp])
    dtheta = basis @ np.array([-cp * st, cp * ct, 0.0])
    return j, dphi, dtheta


def _principal_axis(g: FloatArray) -> FloatArray:
    _, vecs = np.linalg.eigh(g.T @ g)
    return np.asarray(vecs[:, -1], dtype=np.float64)


def _levenberg_marquardt(residual_jacobian: _ResidualFn, x0: FloatArray, *,
                         max_iter: int = 60, tol: float = 1e-10
                         ) -> tuple[FloatArray, float, int]:
    """Minimise ``Σ e²``; returns (x, rms(e), iterations). Marquardt's diagonal scaling."""
    x = x0.copy()
    e, jac = residual_jacobian(x)
    cost = float(e @ e)
    mu = 1e-3
    it = 0
    while it < max_iter:
        it += 1
        jtj, jte = jac.T @ jac, jac.T @ e
        damp = np.diag(np.maximum(np.diag(jtj), 1e-12))
        while True:
            step = np.linalg.solve(jtj + mu * damp, -jte)
            e_new, jac_new = residual_jacobian(x + step)
            cost_new = float(e_new @ e_new)
            if cost_new <= cost:
                mu = max(mu / 3.0, 1e-9)
                break
            mu *= 4.0
            if mu > 1e8:
                return x, float(np.sqrt(cost / max(e.size, 1))), it
        x, e, jac = x + step, e_new, jac_new
        done = cost - cost_new <= tol * max(cost, 1e-300) or float(np.abs(step).max()) < 1e-9
        cost = cost_new
        if done:
            break
    return x, float(np.sqrt(cost / max(e.size, 1))), it


def _pick(mask: BoolArray, max_samples: int) -> NDArray[np.intp]:
    """Indices of ``mask``, thinned evenly to at most ``max_samples`` (deterministic)."""
    idx = np.flatnonzero(mask)
    if idx.size > max_samples:
        idx = idx[np.linspace(0, idx.size - 1, max_samples).round().astype(np.intp)]
    return idx


def _mask(valid: ArrayLike | None, n: int) -> BoolArray:
    return np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)


def _rate_derivative(g: FloatArray, rate_hz: float) -> FloatArray:
    """ġ by the five-point central difference (the paper's third-order approximation)."""
    d = np.zeros_like(g)
    if g.shape[0] >= 5:
        d[2:-2] = (g[:-4] - 8.0 * g[1:-3] + 8.0 * g[3:-1] - g[4:]) * (rate_hz / 12.0)
        d[:2], d[-2:] = d[2], d[-3]
    return d


# ---------------------------------------------------------------------- 1. the hinge axis

class _AxisProblem:
    def __init__(self, g1: FloatArray, g2: FloatArray, b1: FloatArray, b2: FloatArray):
        self.g1, self.g2, self.b1, self.b2 = g1, g2, b1, b2

    @staticmethod
    def _norm_and_grad(g: FloatArray, j: FloatArray) -> tuple[FloatArray, FloatArray]:
        """‖g×j‖ and its gradient w.r.t. j: (|g|²j − (g·j)g)/‖g×j‖."""
        c = np.cross(g, j)
        n = np.maximum(np.linalg.norm(c, axis=1), 1e-12)
        grad = (np.einsum("ij,ij->i", g, g)[:, None] * j - (g @ j)[:, None] * g) / n[:, None]
        return n, grad

    def __call__(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        j1, d1p, d1t = _sph(self.b1, x[0], x[1])
        j2, d2p, d2t = _sph(self.b2, x[2], x[3])
        n1, grad1 = self._norm_and_grad(self.g1, j1)
        n2, grad2 = self._norm_and_grad(self.g2, j2)
        jac = np.stack([grad1 @ d1p, grad1 @ d1t, -(grad2 @ d2p), -(grad2 @ d2t)], axis=1)
        return n1 - n2, jac


def identify_hinge_axes(gyr1_rad_s: ArrayLike, gyr2_rad_s: ArrayLike, *,
                        valid: ArrayLike | None = None,
                        min_rate_rad_s: float = MIN_RATE_RAD_S,
                        max_samples: int = MAX_SAMPLES) -> HingeAxes:
    """The hinge axis in both sensor frames from bias-free gyro rates (paper section 3.1).

    Signs are not resolved here (see :func:`hinge_flexion`); the start is each module's
    principal rotation axis, which in gait is already within tens of degrees of the knee's.
    """
    g1 = np.asarray(gyr1_rad_s, dtype=np.float64)
    g2 = np.asarray(gyr2_rad_s, dtype=np.float64)
    ok = _mask(valid, g1.shape[0]) & np.all(np.isfinite(g1) & np.isfinite(g2), axis=1)
    moving = ok & ((np.linalg.norm(g1, axis=1) > min_rate_rad_s)
                   | (np.linalg.norm(g2, axis=1) > min_rate_rad_s))
    idx = _pick(moving, max_samples)
    if idx.size < 50:
        raise ValueError("too little motion to identify a joint axis (need ≥ 50 moving samples)")
    s1, s2 = g1[idx], g2[idx]
    b1, b2 = _chart(_principal_axis(s1)), _chart(_principal_axis(s2))
    x, rms, iters = _levenberg_marquardt(_AxisProblem(s1, s2, b1, b2), np.zeros(4))
    j1 = _sph(b1, x[0], x[1])[0]
    j2 = _sph(b2, x[2], x[3])[0]
    # pair the signs (see module doc) on every moving sample, the flagged ones too: a clipped
    # rate is too small but has its sign, and without the swings (where a ±250 °/s shank
    # clips) the stance samples alone can correlate either way
    finite = np.all(np.isfinite(g1) & np.isfinite(g2), axis=1)
    turning = finite & ((np.linalg.norm(g1, axis=1) > min_rate_rad_s)
                        | (np.linalg.norm(g2, axis=1) > min_rate_rad_s))
    if float(np.corrcoef(g1[turning] @ j1, g2[turning] @ j2)[0, 1]) < 0.0:
        j2 = -j2
    return HingeAxes(j1=_unit(j1), j2=_unit(j2), rms_residual_rad_s=rms, iterations=iters,
                     samples=int(idx.size))


# ----------------------------------------------------------------- 2. the joint position

def _gamma_matrix(g: FloatArray, dg: FloatArray) -> FloatArray:
    """(N,3,3) M with M·o = g×(g×o) + ġ×o."""
    n = g.shape[0]
    gx = np.zeros((n, 3, 3))
    gx[:, 0, 1], gx[:, 0, 2], gx[:, 1, 2] = -g[:, 2], g[:, 1], -g[:, 0]
    gx[:, 1, 0], gx[:, 2, 0], gx[:, 2, 1] = g[:, 2], -g[:, 1], g[:, 0]
    dx = np.zeros((n, 3, 3))
    dx[:, 0, 1], dx[:, 0, 2], dx[:, 1, 2] = -dg[:, 2], dg[:, 1], -dg[:, 0]
    dx[:, 1, 0], dx[:, 2, 0], dx[:, 2, 1] = dg[:, 2], -dg[:, 1], dg[:, 0]
    return np.asarray(gx @ gx + dx, dtype=np.float64)


class _PositionProblem:
    def __init__(self, a1: FloatArray, m1: FloatArray, a2: FloatArray, m2: FloatArray):
        self.a1, self.m1, self.a2, self.m2 = a1, m1, a2, m2

    @staticmethod
    def _norm_and_grad(a: FloatArray, m: FloatArray, o: FloatArray
                       ) -> tuple[FloatArray, FloatArray]:
        r = a - m @ o
        n = np.maximum(np.linalg.norm(r, axis=1), 1e-12)
        grad = -np.einsum("nji,nj->ni", m, r) / n[:, None]  # −Mᵀr/‖r‖
        return n, grad

    def __call__(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        n1, grad1 = self._norm_and_grad(self.a1, self.m1, x[:3])
        n2, grad2 = self._norm_and_grad(self.a2, self.m2, x[3:])
        return n1 - n2, np.concatenate([grad1, -grad2], axis=1)


def identify_joint_position(gyr1_rad_s: ArrayLike, acc1_m_s2: ArrayLike,
                            gyr2_rad_s: ArrayLike, acc2_m_s2: ArrayLike, rate_hz: float,
                            axes: HingeAxes, *, valid: ArrayLike | None = None,
                            min_rate_rad_s: float = MIN_RATE_RAD_S,
                            max_samples: int = MAX_SAMPLES) -> JointPosition:
    """The joint centre in both sensor frames (paper section 3.2), shifted along the axis to
    the point nearest both sensors (``o1·j1 + o2·j2 = 0``: the paper's choice)."""
    g1 = np.asarray(gyr1_rad_s, dtype=np.float64)
    g2 = np.asarray(gyr2_rad_s, dtype=np.float64)
    a1 = np.asarray(acc1_m_s2, dtype=np.float64)
    a2 = np.asarray(acc2_m_s2, dtype=np.float64)
    finite = np.all(np.isfinite(np.hstack([g1, g2, a1, a2])), axis=1)
    ok = _mask(valid, g1.shape[0]) & finite
    moving = ok & ((np.linalg.norm(g1, axis=1) > min_rate_rad_s)
                   | (np.linalg.norm(g2, axis=1) > min_rate_rad_s))
    idx = _pick(moving, max_samples)
    if idx.size < 50:
        raise ValueError("too little motion to identify the joint position")
    dg1, dg2 = _rate_derivative(g1, rate_hz), _rate_derivative(g2, rate_hz)
    prob = _PositionProblem(a1[idx], _gamma_matrix(g1[idx], dg1[idx]),
                            a2[idx], _gamma_matrix(g2[idx], dg2[idx]))
    x, rms, _ = _levenberg_marquardt(prob, np.zeros(6))
    o1, o2 = x[:3], x[3:]
    shift = 0.5 * (o1 @ axes.j1 + o2 @ axes.j2)
    return JointPosition(o1_m=o1 - shift * axes.j1, o2_m=o2 - shift * axes.j2,
                         rms_residual_m_s2=rms)


# -------------------------------------------------------------------------- 3. the angle

def _plane_basis(j: FloatArray) -> tuple[FloatArray, FloatArray]:
    """x ⟂ j and y = j × x: (x, y, j) right-handed, so angles turn positively about j."""
    x = _unit(np.cross(j, np.eye(3)[int(np.argmin(np.abs(j)))]))
    return x, np.cross(j, x)


def _accelerometer_angle(g: FloatArray, dg: FloatArray, a: FloatArray, o: FloatArray,
                         j: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Angle (rad) of the joint-centre acceleration in the plane ⟂ j, and its length."""
    ac = a - (np.cross(g, np.cross(g, o)) + np.cross(dg, o))
    x, y = _plane_basis(j)
    px, py = ac @ x, ac @ y
    return np.arctan2(py, px), np.hypot(px, py)


@njit(cache=True, nogil=True)
def _wrapped_recurrence(gain: FloatArray, step: FloatArray, acc: FloatArray,
                        y0: float) -> FloatArray:  # pragma: no cover - compiled
    """``y_k = p_k + g_k·wrap(acc_k − p_k)`` with the prediction ``p_k = y_{k−1} + step_k``:
    the accelerometer angle pulls by its difference to the prediction within ±π, so a
    projection that passes ±180° (noise, an axis far off) can never add a turn."""
    n = gain.size
    out = np.empty(n)
    y = y0
    for k in range(n):
        p = y + step[k]
        g = gain[k]
        if g > 0.0:
            d = acc[k] - p
            d = (d + np.pi) % (2.0 * np.pi) - np.pi
            y = p + g * d
        else:
            y = p
        out[k] = y
    return out


def _complementary(rate: FloatArray, acc_angle: FloatArray, acc_ok: BoolArray,
                   gyr_ok: BoolArray, rate_hz: float, tau_s: float,
                   saturated_tau_s: float, restarts: Sequence[int] = ()) -> FloatArray:
    """``α_k = α_pred + λ·wrap(α_acc − α_pred)``, ``α_pred = α_{k−1} + Δt·rate_k``; λ = Δt/τ
    where the accelerometer angle is usable, else 0 (gyro only); where a gyro is invalid
    (clipped: the rate is too small) τ shortens to ``saturated_tau_s``. The difference is
    wrapped against the prediction, not the accelerometer angle unwrapped on its own: that
    counted whole turns on the real neura-walk knees (0 → 1048° over 10 s).

    At each of ``restarts`` (the first sample after a long gap in time, where the angle
    before says nothing) the angle starts afresh from the same filter run backwards over
    the samples after it: converged there, not from one accelerometer sample."""
    dt = 1.0 / rate_hz
    lam = min(dt / tau_s, 0.5)
    lam_sat = min(dt / saturated_tau_s, 0.5)
    acc = np.where(acc_ok, acc_angle, 0.0)
    gain = np.where(acc_ok, np.where(gyr_ok, lam, lam_sat), 0.0)
    step = dt * rate
    starts = [0, *sorted(k for k in restarts if 0 < k < rate.size)]
    edges = [*starts, rate.size]
    out = np.empty(rate.size)
    for a, e in pairwise(edges):
        ok = acc_ok[a:e]
        if not np.any(ok):
            y0 = float(out[a - 1]) if a > 0 else 0.0
            out[a:e] = y0 + np.cumsum(step[a:e])
            continue
        if a == 0:
            y0 = float(acc[a:e][ok][0]) - float(step[0])
        else:  # converged backwards over the piece, then forwards from there
            back = _wrapped_recurrence(gain[a:e][::-1].copy(), -step[a:e][::-1].copy(),
                                       acc[a:e][::-1].copy(),
                                       float(acc[a:e][::-1][ok[::-1]][0]))
            y0 = float(back[-1]) - float(step[a])
        out[a:e] = _wrapped_recurrence(gain[a:e].copy(), step[a:e].copy(), acc[a:e].copy(),
                                       y0)
    return out


def hinge_flexion(gyr1_rad_s: ArrayLike, acc1_m_s2: ArrayLike, gyr2_rad_s: ArrayLike,
                  acc2_m_s2: ArrayLike, rate_hz: float, *,
                  still: tuple[int, int] | None = None,
                  valid1: ArrayLike | None = None, valid2: ArrayLike | None = None,
                  acc_valid1: ArrayLike | None = None, acc_valid2: ArrayLike | None = None,
                  tau_s: float = DEFAULT_TAU_S,
                  saturated_tau_s: float = DEFAULT_SATURATED_TAU_S,
                  axes: HingeAxes | None = None,
                  restarts: Sequence[int] = ()) -> HingeFlexion:
    """Flexion (deg) of a hinge between a proximal (1) and a distal (2) module.

    Args:
        gyr*_rad_s, acc*_m_s2: the two modules' rates and specific forces, one time base.
        rate_hz: the sample rate.
        still: an upright still period (sample range). It gives each gyro's offset (paper
            Eq. 1) and the angle's zero; without it the gyros are used as recorded and the
            zero is the median of the lowest 5 % of the angle (full extension).
        valid*, acc_valid*: gyro / accelerometer validity masks (saturated, stale samples
            are left out of identification; the accelerometer angle skips them).
        tau_s: complementary-filter time constant, see :data:`DEFAULT_TAU_S`.
        saturated_tau_s: the time constant while a gyro is invalid (clipped), see
            :data:`DEFAULT_SATURATED_TAU_S`.
        axes: axes identified before (e.g. on a calibration walk) instead of from these
            data; used as given, signs included.
        restarts: the first sample after each long gap in time (:mod:`fusion.gaps`): the
            angle is not carried across it (the samples are otherwise taken as contiguous).
    """
    if tau_s <= 0.0 or saturated_tau_s <= 0.0:
        raise ValueError("tau_s and saturated_tau_s must be positive")
    g1 = np.asarray(gyr1_rad_s, dtype=np.float64).copy()
    g2 = np.asarray(gyr2_rad_s, dtype=np.float64).copy()
    a1 = np.asarray(acc1_m_s2, dtype=np.float64)
    a2 = np.asarray(acc2_m_s2, dtype=np.float64)
    n = g1.shape[0]
    gv = _mask(valid1, n) & _mask(valid2, n)
    av = _mask(acc_valid1, n) & _mask(acc_valid2, n)
    if still is not None:
        g1 -= gyro_offset(g1, still, valid=valid1)
        g2 -= gyro_offset(g2, still, valid=valid2)
    given = axes is not None
    if axes is None:
        axes = identify_hinge_axes(g1, g2, valid=gv)
    pos = identify_joint_position(g1, a1, g2, a2, rate_hz, axes, valid=gv & av)
    dg1, dg2 = _rate_derivative(g1, rate_hz), _rate_derivative(g2, rate_hz)
    ang1, len1 = _accelerometer_angle(g1, dg1, a1, pos.o1_m, axes.j1)
    ang2, len2 = _accelerometer_angle(g2, dg2, a2, pos.o2_m, axes.j2)
    acc_ok = (av & np.isfinite(ang1) & np.isfinite(ang2)
              & (len1 > MIN_PROJECTED_ACC_M_S2) & (len2 > MIN_PROJECTED_ACC_M_S2))
    rate = np.nan_to_num(g1 @ axes.j1 - g2 @ axes.j2)
    alpha = np.degrees(_complementary(rate, ang2 - ang1, acc_ok, gv, rate_hz, tau_s,
                                      saturated_tau_s, restarts))
    if still is not None:
        alpha -= float(np.mean(alpha[still[0]:still[1]]))
    else:
        alpha -= float(np.median(np.sort(alpha)[:max(1, n // 20)]))
    lo, hi = np.percentile(alpha, [2.0, 98.0])
    if not given and -lo > hi:  # the large excursion is flexion: positive, axes point right
        alpha = -alpha
        axes = HingeAxes(-axes.j1, -axes.j2, axes.rms_residual_rad_s, axes.iterations,
                         axes.samples)
    return HingeFlexion(flexion_deg=alpha, axes=axes, position=pos,
                        zeroed_at_still=still is not None)


class HingeFlexionTracker:
    """The same flexion for a stream (the live view), continued sample by sample.

    :func:`hinge_flexion` on the first seconds of a stream (the alignment's rest and the
    walk after it) gives the axes, the joint centre and the angle so far; this carries the
    complementary filter on from its last sample, causally (ġ by the backward difference
    instead of the central one), zero where the batch result put it: the still posture.

    Args:
        start: :func:`hinge_flexion` of the stream so far (``still`` given: the zero).
        still_acc1, still_acc2: the two modules' mean specific force (m/s², sensor axes)
            over that still period: the accelerometer angle there is the raw angle's zero.
        last_gyr1, last_gyr2: the two rates (rad/s) of the stream's last sample so far.
    """

    def __init__(self, start: HingeFlexion, still_acc1: ArrayLike, still_acc2: ArrayLike,
                 last_gyr1: ArrayLike, last_gyr2: ArrayLike, *, tau_s: float = DEFAULT_TAU_S,
                 saturated_tau_s: float = DEFAULT_SATURATED_TAU_S,
                 bridge_max_s: float = BRIDGE_MAX_S) -> None:
        if tau_s <= 0.0 or saturated_tau_s <= 0.0:
            raise ValueError("tau_s and saturated_tau_s must be positive")
        self.axes, self.position = start.axes, start.position
        self.tau_s, self.saturated_tau_s = tau_s, saturated_tau_s
        self.bridge_max_s = bridge_max_s  # a longer Δt is a gap in time (fusion.gaps)
        zero = np.zeros((1, 3))
        a1, _ = _accelerometer_angle(zero, zero, np.asarray(still_acc1, float).reshape(1, 3),
                                     self.position.o1_m, self.axes.j1)
        a2, _ = _accelerometer_angle(zero, zero, np.asarray(still_acc2, float).reshape(1, 3),
                                     self.position.o2_m, self.axes.j2)
        self.zero_rad = float(a2[0] - a1[0])
        self._alpha = float(np.radians(start.flexion_deg[-1])) + self.zero_rad
        self._g1 = np.asarray(last_gyr1, dtype=np.float64).reshape(3).copy()
        self._g2 = np.asarray(last_gyr2, dtype=np.float64).reshape(3).copy()

    @property
    def flexion_deg(self) -> float:
        return float(np.degrees(self._alpha - self.zero_rad))

    def update(self, gyr1: ArrayLike, acc1: ArrayLike, gyr2: ArrayLike, acc2: ArrayLike,
               dt_s: ArrayLike, *, gyr_ok: ArrayLike | None = None,
               acc_ok: ArrayLike | None = None) -> FloatArray:
        """Flexion (deg) after each of these samples; ``dt_s`` the time since the previous,
        ``gyr_ok``/``acc_ok`` both modules' validity (a clipped gyro: the accelerometer leads)."""
        g1 = np.asarray(gyr1, dtype=np.float64).reshape(-1, 3)
        g2 = np.asarray(gyr2, dtype=np.float64).reshape(-1, 3)
        f1 = np.asarray(acc1, dtype=np.float64).reshape(-1, 3)
        f2 = np.asarray(acc2, dtype=np.float64).reshape(-1, 3)
        dt = np.asarray(dt_s, dtype=np.float64).reshape(-1)
        n = g1.shape[0]
        gv, av = _mask(gyr_ok, n), _mask(acc_ok, n)
        j1, j2 = self.axes.j1, self.axes.j2
        out = np.empty(n)
        for k in range(n):
            h = float(dt[k])
            if not (h > 0.0 and np.all(np.isfinite(g1[k])) and np.all(np.isfinite(g2[k]))):
                out[k] = self.flexion_deg
                continue
            # after a long gap in time the angle before it says nothing: no ġ across the
            # gap, no rate integrated over it, the accelerometer's angle taken whole
            gap = h > self.bridge_max_s
            d1 = np.zeros((1, 3)) if gap else ((g1[k] - self._g1) / h).reshape(1, 3)
            d2 = np.zeros((1, 3)) if gap else ((g2[k] - self._g2) / h).reshape(1, 3)
            self._g1, self._g2 = g1[k].copy(), g2[k].copy()
            ang1, len1 = _accelerometer_angle(g1[k:k + 1], d1, f1[k:k + 1], self.position.o1_m,
                                              j1)
            ang2, len2 = _accelerometer_angle(g2[k:k + 1], d2, f2[k:k + 1], self.position.o2_m,
                                              j2)
            predicted = self._alpha + (0.0 if gap else h * float(g1[k] @ j1 - g2[k] @ j2))
            usable = bool(av[k] and np.isfinite(ang1[0]) and np.isfinite(ang2[0])
                          and len1[0] > MIN_PROJECTED_ACC_M_S2
                          and len2[0] > MIN_PROJECTED_ACC_M_S2)
            if usable:
                lam = 1.0 if gap else min(h / (self.tau_s if gv[k] else self.saturated_tau_s),
                                          0.5)
                target = predicted + float(wrap_angle(ang2[0] - ang1[0] - predicted))
                self._alpha = (1.0 - lam) * predicted + lam * target
            else:
                self._alpha = predicted
            out[k] = self.flexion_deg
        return out


# ------------------------------------------------------------------------- the recording

def _rate_hz(sig: ModuleSignals) -> float:
    return float(1.0 / np.median(sig.intervals_s())) if sig.n_samples > 1 else 1.0


def constraint_knee_flexion(recording: Recording, *, still: tuple[int, int] | None = None,
                            tau_s: float = DEFAULT_TAU_S,
                            bridge_max_s: float = BRIDGE_MAX_S,
                            axes: Mapping[str, HingeAxes] | None = None
                            ) -> dict[str, HingeFlexion]:
    """Magnetometer-free knee flexion, per knee whose thigh and shank modules are present.

    Returns ``{"left_knee": HingeFlexion, "right_knee": ...}`` (a knee is left out when a
    module lacks gyro/accelerometer, the two do not share a time base, or the leg moved too
    little). ``still`` is the upright still period; by default the thigh's initial rest.
    ``axes`` per knee: hinge axes identified elsewhere (signed, e.g. the flexion axes of
    :func:`fusion.functional_axes.leg_axes`), used instead of the gyro identification.
    """
    out: dict[str, HingeFlexion] = {}
    mods: Mapping[str, ModuleSignals] = recording.modules
    for knee, thigh, shank in KNEE_CHAINS:
        if thigh not in mods or shank not in mods:
            continue
        s1, s2 = mods[thigh], mods[shank]
        g1, g2, a1, a2 = s1.gyro_rates(), s2.gyro_rates(), s1.specific_force(), s2.specific_force()
        if g1 is None or g2 is None or a1 is None or a2 is None:
            continue
        if s1.n_samples != s2.n_samples or not np.allclose(s1.time_s, s2.time_s):
            continue
        rest = still
        if rest is None:
            rest = initial_still_period(g1, a1, s1.time_s, gyr_valid=s1.gyr_valid,
                                        acc_valid=s1.acc_valid)
        restarts = sorted({g.index for s, g_ in ((s1, g1), (s2, g2))
                           for g in find_gaps(s.time_s, g_, bridge_max_s=bridge_max_s)
                           if g.reinitialised})
        try:
            out[knee] = hinge_flexion(g1, a1, g2, a2, _rate_hz(s1), still=rest,
                                      valid1=s1.gyr_valid, valid2=s2.gyr_valid,
                                      acc_valid1=s1.acc_valid, acc_valid2=s2.acc_valid,
                                      tau_s=tau_s, restarts=restarts,
                                      axes=(axes or {}).get(knee))
        except ValueError:
            continue
    return out
