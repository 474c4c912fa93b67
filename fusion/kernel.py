"""The compiled stage-1 loop: paper Eqs. 2–7 for one module, one sample at a time.

Pure numba (``cache=True`` so the compile happens once per machine, ``nogil=True`` so the server
can run analyses in threads beside its event loop). Streaming and batch both call
:func:`run_filter`; a chunked run with the state carried over is bit-identical to one run.

Inputs are already in internal units and conventions: gyro rates with the Eq. 1 offset removed,
the magnetometer with hard/soft iron removed. All state lives in one float64 vector so it can be
saved, restored and shipped between processes.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# Coefficient layout (FilterSettings.coefficients)
C_ACC_TAU, C_ACC_W, C_MAG_W, C_KP, C_KI, C_ILIM, C_MAG_MAXDT, C_GAP, C_EXACT, C_HEADING, \
    C_USE_MAG, C_TRAPEZOID = range(12)

# State layout
S_Q = 0          # 4: orientation quaternion, sensor → earth
S_ACC_LP = 4     # 3: Eq. 4 low-passed accelerometer correction, earth axes
S_INTEGRAL = 7   # 3: Eq. 6 integral of σ_λ (rad·s)
S_LAST_GYR = 10  # 3: last valid gyro rate, to bridge gaps
S_MAG_AGE = 13   # 1: time since the last fresh magnetometer sample (s)
S_INIT = 14      # 1: 1 once the orientation has been initialised
S_HAVE_GYR = 15  # 1: 1 once a valid gyro sample has been seen
S_LAST_DT = 16   # 1: the last regular sample interval (s), to recognise a dropped frame
STATE_SIZE = 17

# Diagnostic flags per sample (uint8 bit mask)
F_ACC_USED = 1       # accelerometer correction applied
F_MAG_USED = 2       # fresh magnetometer correction applied
F_GYR_BRIDGED = 4    # gyro sample missing: rotation bridged from neighbours
F_GAP = 8            # interval longer than gap_bridge_max_s
F_NOT_INIT = 16      # no orientation yet (waiting for a valid accelerometer sample)
F_GYR_INVALID = 32   # gyro flagged invalid (e.g. saturated) but used as measured

_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


@_jit
def _init_from_vectors(acc: np.ndarray, mag: np.ndarray, use_mag: bool,
                       q_out: np.ndarray) -> bool:
    """TRIAD: up from the accelerometer, north from the magnetometer's horizontal part."""
    an = math.sqrt(acc[0] ** 2 + acc[1] ** 2 + acc[2] ** 2)
    if not an > 0.0:
        return False
    ux, uy, uz = acc[0] / an, acc[1] / an, acc[2] / an
    if use_mag:
        rx, ry, rz = mag[0], mag[1], mag[2]
    else:
        rx, ry, rz = 0.0, 1.0, 0.0
        if abs(uy) > 0.9:
            rx, ry, rz = 1.0, 0.0, 0.0
    # east = ref × up
    ex, ey, ez = ry * uz - rz * uy, rz * ux - rx * uz, rx * uy - ry * ux
    en = math.sqrt(ex * ex + ey * ey + ez * ez)
    if not en > 1e-9:
        return False
    ex, ey, ez = ex / en, ey / en, ez / en
    nx, ny, nz = uy * ez - uz * ey, uz * ex - ux * ez, ux * ey - uy * ex
    # DCM rows are east, north, up (earth axes in sensor coordinates)
    m00, m01, m02 = ex, ey, ez
    m10, m11, m12 = nx, ny, nz
    m20, m21, m22 = ux, uy, uz
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    q_out[0], q_out[1], q_out[2], q_out[3] = w / n, x / n, y / n, z / n
    return True


@_jit
def _rotate_by(q0: float, q1: float, q2: float, q3: float, a: float, p: float, t: float,
               exact: bool) -> tuple[float, float, float, float]:
    """Eq. 7: turn q by the body-frame angular displacement σ = [α, φ, θ], normalised.

    ``exact``: q ⊗ exp(σ/2). Otherwise the paper's first-order step q + ½·q⊗[0, σ] with
    row 3 as the product gives it, φq0 − θq1 + αq3 (printed with −αq3).
    """
    if exact:
        ang = math.sqrt(a * a + p * p + t * t)
        c = math.cos(0.5 * ang)
        k = math.sin(0.5 * ang) / ang if ang > 1e-12 else 0.5
        dw, dx, dy, dz = c, a * k, p * k, t * k
        n0 = q0 * dw - q1 * dx - q2 * dy - q3 * dz
        n1 = q0 * dx + q1 * dw + q2 * dz - q3 * dy
        n2 = q0 * dy - q1 * dz + q2 * dw + q3 * dx
        n3 = q0 * dz + q1 * dy - q2 * dx + q3 * dw
    else:
        n0 = q0 + 0.5 * (-a * q1 - p * q2 - t * q3)
        n1 = q1 + 0.5 * (a * q0 + t * q2 - p * q3)
        n2 = q2 + 0.5 * (p * q0 - t * q1 + a * q3)
        n3 = q3 + 0.5 * (t * q0 + p * q1 - a * q2)
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    return n0 / nn, n1 / nn, n2 / nn, n3 / nn


@_jit
def run_filter(gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray, dt: np.ndarray,
               gyr_ok: np.ndarray, acc_ok: np.ndarray, mag_ok: np.ndarray,
               coeffs: np.ndarray, state: np.ndarray,
               q_out: np.ndarray, flags_out: np.ndarray) -> None:
    """Run the double-stage filter's stage 1 over ``len(dt)`` samples, updating ``state``.

    ``dt[i]`` is the interval ending at sample ``i``. Writes ``q_out[i]`` (orientation after
    sample ``i``) and ``flags_out[i]`` (``F_*`` bits).
    """
    tau = coeffs[C_ACC_TAU]
    w_acc = coeffs[C_ACC_W]
    w_mag = coeffs[C_MAG_W]
    kp = coeffs[C_KP]
    ki = coeffs[C_KI]
    ilim = coeffs[C_ILIM]
    mag_maxdt = coeffs[C_MAG_MAXDT]
    gap_max = coeffs[C_GAP]
    exact = coeffs[C_EXACT] > 0.5
    heading_only = coeffs[C_HEADING] > 0.5
    use_mag = coeffs[C_USE_MAG] > 0.5
    trapezoid = coeffs[C_TRAPEZOID] > 0.5
    i_max = ilim / ki if ki > 0.0 else 0.0

    q0, q1, q2, q3 = state[0], state[1], state[2], state[3]
    sx, sy, sz = state[S_ACC_LP], state[S_ACC_LP + 1], state[S_ACC_LP + 2]
    ix, iy, iz = state[S_INTEGRAL], state[S_INTEGRAL + 1], state[S_INTEGRAL + 2]
    lgx, lgy, lgz = state[S_LAST_GYR], state[S_LAST_GYR + 1], state[S_LAST_GYR + 2]
    mag_age = state[S_MAG_AGE]
    initialised = state[S_INIT] > 0.5
    have_gyr = state[S_HAVE_GYR] > 0.5
    last_dt = state[S_LAST_DT]
    qtmp = np.empty(4)

    for i in range(dt.shape[0]):
        flags = 0
        h = dt[i]
        a_ok = acc_ok[i]
        m_ok = use_mag and mag_ok[i]

        # --- Start-up: orientation of the first usable accelerometer (+ magnetometer) sample
        if not initialised:
            if a_ok and (m_ok or not use_mag) and \
                    _init_from_vectors(acc[i], mag[i], use_mag, qtmp):
                q0, q1, q2, q3 = qtmp[0], qtmp[1], qtmp[2], qtmp[3]
                initialised = True
                mag_age = 0.0
            else:
                q_out[i, 0] = math.nan
                q_out[i, 1] = math.nan
                q_out[i, 2] = math.nan
                q_out[i, 3] = math.nan
                flags_out[i] = F_NOT_INIT
                if gyr_ok[i]:
                    lgx, lgy, lgz = gyr[i, 0], gyr[i, 1], gyr[i, 2]
                    have_gyr = True
                continue

        # --- Eq. 1: body-frame rotation rate (offset already removed); gaps bridged
        gx, gy, gz = gyr[i, 0], gyr[i, 1], gyr[i, 2]
        g_finite = math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz)
        if gyr_ok[i]:
            if h > gap_max:
                flags |= F_GAP
            elif have_gyr and last_dt > 0.0 and h > 1.5 * last_dt:
                # a dropped frame: carry the rotation of the gap by the mean rate around it
                gx, gy, gz = 0.5 * (gx + lgx), 0.5 * (gy + lgy), 0.5 * (gz + lgz)
                flags |= F_GYR_BRIDGED
            elif trapezoid and have_gyr:
                # point samples: the rotation over the interval is the mean of its end rates
                gx, gy, gz = 0.5 * (gx + lgx), 0.5 * (gy + lgy), 0.5 * (gz + lgz)
        elif g_finite:
            flags |= F_GYR_INVALID  # e.g. saturated: the clipped value is the best bound
        else:
            gx, gy, gz = lgx, lgy, lgz
            flags |= F_GYR_BRIDGED
        if gyr_ok[i]:
            lgx, lgy, lgz = gyr[i, 0], gyr[i, 1], gyr[i, 2]
            have_gyr = True
        if last_dt <= 0.0 or h <= 1.5 * last_dt:
            last_dt = h

        # The corrections compare sample i's measurements with the orientation the gyro
        # predicts for sample i (not the previous one, which would lag by one sample).
        p0, p1, p2, p3 = _rotate_by(q0, q1, q2, q3, gx * h, gy * h, gz * h, exact)

        # Earth up in sensor axes: third row of the DCM, i.e. Eq. 2's [0,0,1]·DCM
        vx = 2.0 * (p1 * p3 - p0 * p2)
        vy = 2.0 * (p2 * p3 + p0 * p1)
        vz = p0 * p0 - p1 * p1 - p2 * p2 + p3 * p3

        ex = 0.0
        ey = 0.0
        ez = 0.0
        # Rows of the predicted DCM (sensor → earth); row 2 is the earth up in sensor axes
        r00 = p0 * p0 + p1 * p1 - p2 * p2 - p3 * p3
        r01 = 2.0 * (p1 * p2 - p0 * p3)
        r02 = 2.0 * (p1 * p3 + p0 * p2)
        r10 = 2.0 * (p1 * p2 + p0 * p3)
        r11 = p0 * p0 - p1 * p1 + p2 * p2 - p3 * p3
        r12 = 2.0 * (p2 * p3 - p0 * p1)

        # --- Eq. 2 and Eq. 4: accelerometer correction σ_λa = v × v̂, low-passed. The low
        # pass runs on the correction in earth axes (a horizontal tilt-error axis): in sensor
        # axes it would smear the correction over the segment's own rotation, which turns
        # negative feedback into positive at a few hundred °/s (measured: BROAD trial 21
        # diverges to 145° error).
        if a_ok:
            ax, ay, az = acc[i, 0], acc[i, 1], acc[i, 2]
            an = math.sqrt(ax * ax + ay * ay + az * az)
            if an > 0.0:
                ax, ay, az = ax / an, ay / an, az / an
                cx = ay * vz - az * vy
                cy = az * vx - ax * vz
                cz = ax * vy - ay * vx
                wx = math.exp(-h / tau) if tau > 0.0 else 0.0
                sx = wx * sx + (1.0 - wx) * (r00 * cx + r01 * cy + r02 * cz)
                sy = wx * sy + (1.0 - wx) * (r10 * cx + r11 * cy + r12 * cz)
                sz = wx * sz + (1.0 - wx) * (vx * cx + vy * cy + vz * cz)
                ex += w_acc * (r00 * sx + r10 * sy + vx * sz)  # back to sensor axes: DCMᵀ·s
                ey += w_acc * (r01 * sx + r11 * sy + vy * sz)
                ez += w_acc * (r02 * sx + r12 * sy + vz * sz)
                flags |= F_ACC_USED

        # --- Eq. 3: magnetometer correction against a dip-free reference direction
        mag_age += h
        if m_ok:
            mx, my, mz = mag[i, 0], mag[i, 1], mag[i, 2]
            mn = math.sqrt(mx * mx + my * my + mz * mz)
            if mn > 0.0:
                mx, my, mz = mx / mn, my / mn, mz / mn
                # field in earth axes: DCM · h
                hx = r00 * mx + r01 * my + r02 * mz
                hy = r10 * mx + r11 * my + r12 * mz
                hz = vx * mx + vy * my + vz * mz
                bn = math.sqrt(hx * hx + hy * hy)  # horizontal (north) component
                # reference b = [0, bn, hz] back in sensor axes: ĥ = DCMᵀ · b
                rx = r10 * bn + vx * hz
                ry = r11 * bn + vy * hz
                rz = r12 * bn + vz * hz
                if heading_only:
                    # heading error alone, sin ψ = east part of the horizontal field, about
                    # the earth vertical: no tilt, and a gain that does not fade with the dip
                    d = hx / bn if bn > 1e-3 else 0.0
                    cx, cy, cz = d * vx, d * vy, d * vz
                else:
                    cx = my * rz - mz * ry
                    cy = mz * rx - mx * rz
                    cz = mx * ry - my * rx
                weight = w_mag * min(mag_age, mag_maxdt) / h if h > 0.0 else w_mag
                ex += weight * cx
                ey += weight * cy
                ez += weight * cz
                flags |= F_MAG_USED
            mag_age = 0.0

        # --- Eq. 6: PI controller on the combined correction σ_λ (Eq. 5)
        if ki > 0.0:
            ix = min(max(ix + ex * h, -i_max), i_max)
            iy = min(max(iy + ey * h, -i_max), i_max)
            iz = min(max(iz + ez * h, -i_max), i_max)
        ax_ = (gx + kp * ex + ki * ix) * h  # angular displacement σ = [α, φ, θ]
        ay_ = (gy + kp * ey + ki * iy) * h
        az_ = (gz + kp * ez + ki * iz) * h

        # --- Eq. 7: quaternion update q ⊗ [0, σ], normalised
        q0, q1, q2, q3 = _rotate_by(q0, q1, q2, q3, ax_, ay_, az_, exact)

        q_out[i, 0] = q0
        q_out[i, 1] = q1
        q_out[i, 2] = q2
        q_out[i, 3] = q3
        flags_out[i] = flags

    state[0], state[1], state[2], state[3] = q0, q1, q2, q3
    state[S_ACC_LP], state[S_ACC_LP + 1], state[S_ACC_LP + 2] = sx, sy, sz
    state[S_INTEGRAL], state[S_INTEGRAL + 1], state[S_INTEGRAL + 2] = ix, iy, iz
    state[S_LAST_GYR], state[S_LAST_GYR + 1], state[S_LAST_GYR + 2] = lgx, lgy, lgz
    state[S_MAG_AGE] = mag_age
    state[S_INIT] = 1.0 if initialised else 0.0
    state[S_HAVE_GYR] = 1.0 if have_gyr else 0.0
    state[S_LAST_DT] = last_dt


def new_state(initial_orientation: np.ndarray | None = None) -> np.ndarray:
    """A fresh state vector; with ``initial_orientation`` the start-up step is skipped."""
    state = np.zeros(STATE_SIZE)
    state[0] = 1.0
    if initial_orientation is not None:
        q = np.asarray(initial_orientation, dtype=np.float64)
        state[:4] = q / np.linalg.norm(q)
        state[S_INIT] = 1.0
    return state
