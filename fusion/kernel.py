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
# Extensions beyond the paper (0 in the first coefficient of each group disables the group)
C_REST_MIN_T, C_REST_TH_GYR, C_REST_TH_ACC, C_REST_TAU, C_REST_BIAS_TAU, C_REST_MAX_BIAS = \
    range(12, 18)
C_ACC_IN_TAU, C_ACC_GATE = range(18, 20)
C_MAG_REJ_NORM, C_MAG_REJ_DIP, C_MAG_REF_TAU, C_MAG_MIN_UNDIST, C_MAG_MAX_REJ, C_MAG_NEW_T, \
    C_MAG_NEW_MIN_GYR = range(20, 27)
C_REST_BIAS_WINDOW = 27
C_SAT_STANCE_T, C_SAT_STANCE_GYR, C_SAT_STANCE_ACC, C_SAT_TAU, C_SAT_GAIN = range(28, 33)
N_COEFFS = 33

# State layout
S_Q = 0          # 4: orientation quaternion, sensor → earth
S_ACC_LP = 4     # 3: Eq. 4 low-passed accelerometer correction, earth axes
S_INTEGRAL = 7   # 3: Eq. 6 integral of σ_λ (rad·s)
S_LAST_GYR = 10  # 3: last valid gyro rate, to bridge gaps
S_MAG_AGE = 13   # 1: time since the last fresh magnetometer sample (s)
S_INIT = 14      # 1: 1 once the orientation has been initialised
S_HAVE_GYR = 15  # 1: 1 once a valid gyro sample has been seen
S_LAST_DT = 16   # 1: the last regular sample interval (s), to recognise a dropped frame
# --- extensions (all zero in a fresh state; untouched when their extension is off)
S_BIAS = 17          # 3: gyro bias learnt at rest (rad/s), subtracted from every rate
S_REST_GYR_LP = 20   # 3: low-passed gyro rate of the rest detector (rad/s)
S_REST_ACC_LP = 23   # 3: low-passed specific force of the rest detector (m/s²)
S_REST_T = 26        # 1: time the rest conditions have held (s)
S_REST_LP_INIT = 27  # 1: 1 once the rest detector's low passes hold a sample
S_ACC_IN = 28        # 3: specific force low-passed in the almost-inertial frame (m/s², earth)
S_ACC_IN_INIT = 31   # 1: 1 once S_ACC_IN holds a sample
S_MAG_REF_NORM = 32  # 1: reference field norm (magnetometer units; 0 = not known yet)
S_MAG_REF_ELEV = 33  # 1: reference field elevation (rad; −dip)
S_MAG_UNDIST_T = 34  # 1: time the field has been plausible without a break (s)
S_MAG_DIST_T = 35    # 1: time the field has been implausible without a break (s)
S_MAG_CAND_NORM = 36  # 1: candidate new field norm (a different room)
S_MAG_CAND_ELEV = 37  # 1: candidate new field elevation (rad)
S_MAG_CAND_T = 38    # 1: time the candidate has been stable while moving (s)
S_STANCE_T = 39      # 1: time the stance conditions have held without a break (s)
S_SAT_PENDING = 40   # 1: 1 when the gyro saturated since the last post-saturation stance
S_SAT_STANCE = 41    # 1: 1 during a post-saturation stance (inclination re-learnt fast)
# --- gaps in time (zero after any sample with gyro data, so a gap-free run never sets them)
S_GYR_AGE = 42       # 1: time since the last sample with gyro data (s), over missing rows
S_REINIT = 43        # 1: 1 from a long gap until the orientation is re-initialised
STATE_SIZE = 44

# Diagnostic flags per sample (uint8 bit mask)
F_ACC_USED = 1       # accelerometer correction applied
F_MAG_USED = 2       # fresh magnetometer correction applied
F_GYR_BRIDGED = 4    # gyro sample missing: rotation bridged from neighbours
F_GAP = 8            # more than gap_bridge_max_s without gyro data: (waiting to be) re-initialised
F_NOT_INIT = 16      # no orientation yet (waiting for a valid accelerometer sample)
F_GYR_INVALID = 32   # gyro flagged invalid (e.g. saturated) but used as measured
F_MAG_DISTURBED = 64  # fresh magnetometer sample judged disturbed (norm/dip off the reference)
F_REST = 128          # rest detected: the gyro bias follows the low-passed gyro

#: Standard gravity (m/s²), the centre of the specific-force gate.
GRAVITY_M_S2 = 9.80665

# Layout of the magnetic-disturbance block (state[S_MAG_REF_NORM:][:M_SIZE])
M_REF_NORM, M_REF_ELEV, M_UNDIST_T, M_DIST_T, M_CAND_NORM, M_CAND_ELEV, M_CAND_T = range(7)
M_SIZE = 7

_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


@_jit
def _mag_disturbed(norm: float, up_part: float, dt_m: float, gx: float, gy: float, gz: float,
                   tol_norm: float, tol_elev: float, ref_tau: float, min_undist: float,
                   new_t: float, new_min_gyr: float, m: np.ndarray) -> bool:
    """Judge one fresh magnetometer sample against the reference field; update ``m``.

    ``norm`` is the field norm, ``up_part`` the unit field's component along the estimated
    earth up (sin of the elevation, −sin dip), ``dt_m`` the time since the previous fresh
    sample. Plausible = norm within ``tol_norm`` (relative) and elevation within ``tol_elev``
    (rad) of the reference. The reference follows plausible samples with the time constant
    ``ref_tau``; after a disturbance the field must be plausible for ``min_undist`` before it
    is trusted again. An implausible field that stays stable (a candidate) for ``new_t`` while
    the sensor turns faster than ``new_min_gyr`` becomes the new reference (another room).
    Returns True while the heading correction should not trust the sample.
    """
    elev = math.asin(min(max(up_part, -1.0), 1.0))
    if not m[M_REF_NORM] > 0.0:  # no reference known: the first sample is it
        m[M_REF_NORM], m[M_REF_ELEV] = norm, elev
        m[M_UNDIST_T] = min_undist
    plausible = (abs(norm - m[M_REF_NORM]) <= tol_norm * m[M_REF_NORM]
                 and abs(elev - m[M_REF_ELEV]) <= tol_elev)
    if plausible:
        m[M_UNDIST_T] += dt_m
        m[M_CAND_T] = 0.0
        if m[M_UNDIST_T] >= min_undist:
            m[M_DIST_T] = 0.0
            w = 1.0 - math.exp(-dt_m / ref_tau) if ref_tau > 0.0 else 0.0
            m[M_REF_NORM] += w * (norm - m[M_REF_NORM])
            m[M_REF_ELEV] += w * (elev - m[M_REF_ELEV])
            return False
        m[M_DIST_T] += dt_m
        return True
    m[M_UNDIST_T] = 0.0
    m[M_DIST_T] += dt_m
    if new_t > 0.0:
        if m[M_CAND_NORM] > 0.0 and abs(norm - m[M_CAND_NORM]) <= tol_norm * m[M_CAND_NORM] \
                and abs(elev - m[M_CAND_ELEV]) <= tol_elev:
            w = 1.0 - math.exp(-dt_m / ref_tau) if ref_tau > 0.0 else 0.0
            m[M_CAND_NORM] += w * (norm - m[M_CAND_NORM])
            m[M_CAND_ELEV] += w * (elev - m[M_CAND_ELEV])
            if gx * gx + gy * gy + gz * gz >= new_min_gyr * new_min_gyr:
                m[M_CAND_T] += dt_m
        else:
            m[M_CAND_NORM], m[M_CAND_ELEV], m[M_CAND_T] = norm, elev, 0.0
        if m[M_CAND_T] >= new_t:  # a lasting new field: accept it as the reference
            m[M_REF_NORM], m[M_REF_ELEV] = m[M_CAND_NORM], m[M_CAND_ELEV]
            m[M_CAND_T] = 0.0
            m[M_UNDIST_T] = min_undist
            m[M_DIST_T] = 0.0
            return False
    return True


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
    # extensions
    rest_min_t = coeffs[C_REST_MIN_T]
    rest_on = rest_min_t > 0.0
    rest_th_gyr2 = coeffs[C_REST_TH_GYR] ** 2
    rest_th_acc2 = coeffs[C_REST_TH_ACC] ** 2
    rest_tau = coeffs[C_REST_TAU]
    bias_tau = coeffs[C_REST_BIAS_TAU]
    max_bias2 = coeffs[C_REST_MAX_BIAS] ** 2
    bias_win = coeffs[C_REST_BIAS_WINDOW]
    acc_in_tau = coeffs[C_ACC_IN_TAU]
    acc_in = acc_in_tau > 0.0
    acc_gate = coeffs[C_ACC_GATE]
    rej_norm = coeffs[C_MAG_REJ_NORM]
    mag_rej = rej_norm > 0.0
    rej_dip = coeffs[C_MAG_REJ_DIP]
    ref_tau = coeffs[C_MAG_REF_TAU]
    min_undist = coeffs[C_MAG_MIN_UNDIST]
    max_rej = coeffs[C_MAG_MAX_REJ]
    new_t = coeffs[C_MAG_NEW_T]
    new_min_gyr = coeffs[C_MAG_NEW_MIN_GYR]
    stance_min_t = coeffs[C_SAT_STANCE_T]
    sat_on = stance_min_t > 0.0
    stance_gyr2 = coeffs[C_SAT_STANCE_GYR] ** 2
    stance_acc = coeffs[C_SAT_STANCE_ACC]
    sat_tau = coeffs[C_SAT_TAU]
    sat_extra = coeffs[C_SAT_GAIN] - 1.0

    q0, q1, q2, q3 = state[0], state[1], state[2], state[3]
    sx, sy, sz = state[S_ACC_LP], state[S_ACC_LP + 1], state[S_ACC_LP + 2]
    ix, iy, iz = state[S_INTEGRAL], state[S_INTEGRAL + 1], state[S_INTEGRAL + 2]
    lgx, lgy, lgz = state[S_LAST_GYR], state[S_LAST_GYR + 1], state[S_LAST_GYR + 2]
    mag_age = state[S_MAG_AGE]
    initialised = state[S_INIT] > 0.5
    have_gyr = state[S_HAVE_GYR] > 0.5
    last_dt = state[S_LAST_DT]
    bx, by, bz = state[S_BIAS], state[S_BIAS + 1], state[S_BIAS + 2]
    rgx, rgy, rgz = state[S_REST_GYR_LP], state[S_REST_GYR_LP + 1], state[S_REST_GYR_LP + 2]
    rax, ray, raz = state[S_REST_ACC_LP], state[S_REST_ACC_LP + 1], state[S_REST_ACC_LP + 2]
    rest_t = state[S_REST_T]
    rest_lp_init = state[S_REST_LP_INIT] > 0.5
    fix, fiy, fiz = state[S_ACC_IN], state[S_ACC_IN + 1], state[S_ACC_IN + 2]
    acc_in_init = state[S_ACC_IN_INIT] > 0.5
    mstate = state[S_MAG_REF_NORM:S_MAG_REF_NORM + M_SIZE].copy()
    stance_t = state[S_STANCE_T]
    sat_pending = state[S_SAT_PENDING] > 0.5
    sat_stance = state[S_SAT_STANCE] > 0.5
    gyr_age = state[S_GYR_AGE]
    reinit = state[S_REINIT] > 0.5
    qtmp = np.empty(4)

    for i in range(dt.shape[0]):
        flags = 0
        h = dt[i]
        a_ok = acc_ok[i]
        m_ok = use_mag and mag_ok[i]
        gx, gy, gz = gyr[i, 0], gyr[i, 1], gyr[i, 2]
        g_finite = math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz)
        g_present = gyr_ok[i] or g_finite  # a clipped sample is data; a missing one is not

        # --- Gaps in time: more than gap_max without gyro data (timestamps that jump, or
        # rows of missing samples) leaves the orientation unknown, whatever the gyro said at
        # either end: the filter re-initialises from the next accelerometer (+ magnetometer)
        # sample, its orientation-bound memory reset (reset_after_gap); shorter gaps are
        # bridged below. Inside a long run of missing rows nothing is output (NaN).
        if initialised:
            gyr_age += h
            if gyr_age - (last_dt if last_dt > 0.0 else h) > gap_max:
                flags |= F_GAP
                if not g_present:
                    q_out[i, 0] = math.nan
                    q_out[i, 1] = math.nan
                    q_out[i, 2] = math.nan
                    q_out[i, 3] = math.nan
                    flags_out[i] = flags | F_NOT_INIT
                    continue
                # the same entries as reset_after_gap (the batch form's door)
                sx, sy, sz = 0.0, 0.0, 0.0
                fix, fiy, fiz = 0.0, 0.0, GRAVITY_M_S2  # gravity along the new estimate's up
                rest_lp_init = False
                rest_t = 0.0
                stance_t = 0.0
                sat_pending = False
                sat_stance = False
                have_gyr = False
                initialised = False
                reinit = True
            elif g_present:
                gyr_age = 0.0

        # --- Start-up: orientation of the first usable accelerometer (+ magnetometer) sample;
        # re-initialising without a magnetometer, the heading held from before the gap
        if not initialised:
            started = False
            if reinit:
                flags |= F_GAP
            if a_ok and (m_ok or not use_mag):
                if reinit and not use_mag:
                    # earth north in sensor axes: the held DCM's second row
                    qtmp[0] = 2.0 * (q1 * q2 + q0 * q3)
                    qtmp[1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
                    qtmp[2] = 2.0 * (q2 * q3 - q0 * q1)
                    started = _init_from_vectors(acc[i], qtmp[:3].copy(), True, qtmp)
                else:
                    started = _init_from_vectors(acc[i], mag[i], use_mag, qtmp)
            if started:
                q0, q1, q2, q3 = qtmp[0], qtmp[1], qtmp[2], qtmp[3]
                initialised = True
                mag_age = 0.0
                gyr_age = 0.0
                if reinit:
                    h = 0.0  # this sample starts afresh (as a batch run's first, dt 0)
                    reinit = False
            else:
                q_out[i, 0] = math.nan
                q_out[i, 1] = math.nan
                q_out[i, 2] = math.nan
                q_out[i, 3] = math.nan
                flags_out[i] = flags | F_NOT_INIT
                if gyr_ok[i]:
                    lgx, lgy, lgz = gyr[i, 0], gyr[i, 1], gyr[i, 2]
                    have_gyr = True
                continue

        # --- Eq. 1: body-frame rotation rate (offset already removed); gaps bridged
        if gyr_ok[i]:
            if have_gyr and last_dt > 0.0 and h > 1.5 * last_dt:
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

        # --- Extension 1: rest detection during the recording; at rest the gyro bias follows
        # the low-passed gyro, and the bias is removed from every rate
        if rest_on:
            if gyr_ok[i] and a_ok:
                if rest_lp_init:
                    wr = math.exp(-h / rest_tau) if rest_tau > 0.0 else 0.0
                    rgx = wr * rgx + (1.0 - wr) * gyr[i, 0]
                    rgy = wr * rgy + (1.0 - wr) * gyr[i, 1]
                    rgz = wr * rgz + (1.0 - wr) * gyr[i, 2]
                    rax = wr * rax + (1.0 - wr) * acc[i, 0]
                    ray = wr * ray + (1.0 - wr) * acc[i, 1]
                    raz = wr * raz + (1.0 - wr) * acc[i, 2]
                else:
                    rgx, rgy, rgz = gyr[i, 0], gyr[i, 1], gyr[i, 2]
                    rax, ray, raz = acc[i, 0], acc[i, 1], acc[i, 2]
                    rest_lp_init = True
                dev_g = (gyr[i, 0] - rgx) ** 2 + (gyr[i, 1] - rgy) ** 2 + (gyr[i, 2] - rgz) ** 2
                dev_a = (acc[i, 0] - rax) ** 2 + (acc[i, 1] - ray) ** 2 + (acc[i, 2] - raz) ** 2
                if dev_g < rest_th_gyr2 and dev_a < rest_th_acc2 and \
                        rgx * rgx + rgy * rgy + rgz * rgz < max_bias2:
                    rest_t += h
                    if rest_t >= rest_min_t:
                        # with a window: b is the running mean of ω̄ over this rest (its
                        # start weighted as bias_tau of evidence), up to the window, so a
                        # short or wobbly rest cannot make b jump to its last half second
                        t_b = min(bias_tau + (rest_t - rest_min_t), bias_win) \
                            if bias_win > bias_tau else bias_tau
                        wb = math.exp(-h / t_b) if t_b > 0.0 else 0.0
                        bx = wb * bx + (1.0 - wb) * rgx
                        by = wb * by + (1.0 - wb) * rgy
                        bz = wb * bz + (1.0 - wb) * rgz
                        # the bias now lives in b: the PI integral lets go of its share
                        ix, iy, iz = wb * ix, wb * iy, wb * iz
                        flags |= F_REST
                else:
                    rest_t = 0.0
            else:
                rest_t = 0.0
            gx, gy, gz = gx - bx, gy - by, gz - bz

        # --- Extension 4: a saturated gyro under-reports the rotation, so the estimate leaves
        # the clipped span tilted, and the inertial low pass (extension 2) still holds
        # gravity in the frame the clipped rates corrupted: it reports "level" for seconds.
        # At the next stance (low rate, |a| ≈ g: the accelerometer is gravity alone) both
        # low passes shorten to sat_tau and the accelerometer's proportional weight grows,
        # until the stance ends; the PI integral does not see the boost (not a gyro bias).
        if sat_on:
            if not gyr_ok[i] and g_finite:
                sat_pending = True
            still = False
            if gyr_ok[i] and a_ok:
                an_s = math.sqrt(acc[i, 0] ** 2 + acc[i, 1] ** 2 + acc[i, 2] ** 2)
                still = gx * gx + gy * gy + gz * gz < stance_gyr2 and \
                    abs(an_s - GRAVITY_M_S2) < stance_acc
            if still:
                stance_t += h
                if stance_t >= stance_min_t and sat_pending:
                    sat_stance = True
                    sat_pending = False
            else:
                stance_t = 0.0
                sat_stance = False
        boost = sat_on and sat_stance
        tau_i = min(tau, sat_tau) if boost else tau
        kx = 0.0
        ky = 0.0
        kz = 0.0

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
            # Extension 2b: a specific force far from 1 g is mostly linear acceleration
            if an > 0.0 and acc_gate > 0.0 and abs(an - GRAVITY_M_S2) > acc_gate:
                an = 0.0
            if an > 0.0 and acc_in:
                # Extension 2a: low-pass the specific force in the almost-inertial frame
                # (earth axes of the gyro-propagated estimate, corrections undone below):
                # linear accelerations average out there, gravity stays put
                fx = r00 * ax + r01 * ay + r02 * az
                fy = r10 * ax + r11 * ay + r12 * az
                fz = vx * ax + vy * ay + vz * az
                if acc_in_init:
                    t_in = min(acc_in_tau, sat_tau) if boost else acc_in_tau
                    wi = math.exp(-h / t_in) if t_in > 0.0 else 0.0
                    fix = wi * fix + (1.0 - wi) * fx
                    fiy = wi * fiy + (1.0 - wi) * fy
                    fiz = wi * fiz + (1.0 - wi) * fz
                else:
                    fix, fiy, fiz = fx, fy, fz
                    acc_in_init = True
                fn = math.sqrt(fix * fix + fiy * fiy + fiz * fiz)
                wx = math.exp(-h / tau_i) if tau_i > 0.0 else 0.0
                # earth-axes correction (f̄/|f̄|) × up
                sx = wx * sx + (1.0 - wx) * (fiy / fn)
                sy = wx * sy - (1.0 - wx) * (fix / fn)
                sz = wx * sz
                ex += w_acc * (r00 * sx + r10 * sy + vx * sz)
                ey += w_acc * (r01 * sx + r11 * sy + vy * sz)
                ez += w_acc * (r02 * sx + r12 * sy + vz * sz)
                flags |= F_ACC_USED
            elif an > 0.0:
                ax, ay, az = ax / an, ay / an, az / an
                cx = ay * vz - az * vy
                cy = az * vx - ax * vz
                cz = ax * vy - ay * vx
                wx = math.exp(-h / tau_i) if tau_i > 0.0 else 0.0
                sx = wx * sx + (1.0 - wx) * (r00 * cx + r01 * cy + r02 * cz)
                sy = wx * sy + (1.0 - wx) * (r10 * cx + r11 * cy + r12 * cz)
                sz = wx * sz + (1.0 - wx) * (vx * cx + vy * cy + vz * cz)
                ex += w_acc * (r00 * sx + r10 * sy + vx * sz)  # back to sensor axes: DCMᵀ·s
                ey += w_acc * (r01 * sx + r11 * sy + vy * sz)
                ez += w_acc * (r02 * sx + r12 * sy + vz * sz)
                flags |= F_ACC_USED
            if boost and flags & F_ACC_USED:
                # extension 4: the extra accelerometer weight (proportional path only)
                kx = sat_extra * w_acc * (r00 * sx + r10 * sy + vx * sz)
                ky = sat_extra * w_acc * (r01 * sx + r11 * sy + vy * sz)
                kz = sat_extra * w_acc * (r02 * sx + r12 * sy + vz * sz)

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
                # Extension 3: judge the sample by norm and elevation (−dip)
                if mag_rej and _mag_disturbed(mn, hz, min(mag_age, gap_max), gx, gy, gz,
                                              rej_norm, rej_dip, ref_tau, min_undist, new_t,
                                              new_min_gyr, mstate):
                    flags |= F_MAG_DISTURBED
                    if max_rej <= 0.0 or mstate[M_DIST_T] < max_rej:
                        weight = 0.0
                if weight != 0.0 or not mag_rej:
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
        px, py, pz = ex, ey, ez  # the proportional path: σ_λ plus extension 4's boost
        if boost:
            px, py, pz = ex + kx, ey + ky, ez + kz
        if acc_in and acc_in_init:
            # the proportional correction turns the estimate's earth axes by δ = DCM·K_p·e·Δt;
            # turning the filtered force with them keeps its frame gyro-only (almost inertial)
            cx, cy, cz = kp * px * h, kp * py * h, kp * pz * h
            dx = r00 * cx + r01 * cy + r02 * cz
            dy = r10 * cx + r11 * cy + r12 * cz
            dz = vx * cx + vy * cy + vz * cz
            fix, fiy, fiz = (fix + dy * fiz - dz * fiy, fiy + dz * fix - dx * fiz,
                             fiz + dx * fiy - dy * fix)
        ax_ = (gx + kp * px + ki * ix) * h  # angular displacement σ = [α, φ, θ]
        ay_ = (gy + kp * py + ki * iy) * h
        az_ = (gz + kp * pz + ki * iz) * h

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
    state[S_GYR_AGE] = gyr_age
    state[S_REINIT] = 1.0 if reinit else 0.0
    if rest_on:
        state[S_BIAS], state[S_BIAS + 1], state[S_BIAS + 2] = bx, by, bz
        state[S_REST_GYR_LP], state[S_REST_GYR_LP + 1], state[S_REST_GYR_LP + 2] = rgx, rgy, rgz
        state[S_REST_ACC_LP], state[S_REST_ACC_LP + 1], state[S_REST_ACC_LP + 2] = rax, ray, raz
        state[S_REST_T] = rest_t
        state[S_REST_LP_INIT] = 1.0 if rest_lp_init else 0.0
    if acc_in:
        state[S_ACC_IN], state[S_ACC_IN + 1], state[S_ACC_IN + 2] = fix, fiy, fiz
        state[S_ACC_IN_INIT] = 1.0 if acc_in_init else 0.0
    if mag_rej:
        state[S_MAG_REF_NORM:S_MAG_REF_NORM + M_SIZE] = mstate
    if sat_on:
        state[S_STANCE_T] = stance_t
        state[S_SAT_PENDING] = 1.0 if sat_pending else 0.0
        state[S_SAT_STANCE] = 1.0 if sat_stance else 0.0


def reset_after_gap(state: np.ndarray, orientation: np.ndarray | None = None) -> None:
    """What the kernel does at a long gap, for the batch form to do with a better start.

    Resets the memory tied to the orientation or to the time before the gap: Eq. 4's
    correction low pass (earth axes of the old estimate), the inertial low pass of the
    specific force (to gravity along the new estimate's up: seeded from one sample in
    gait it would hold that sample's linear acceleration for seconds), the rest detector's
    low passes and timer, the stance and saturation state. Keeps what belongs to the
    sensor: the gyro bias (rest-learnt and the PI integral), the field reference. With
    ``orientation`` the filter starts there at its next sample (give that sample Δt = 0);
    without, it re-initialises from the next usable accelerometer (+ magnetometer) sample,
    keeping the held heading without a magnetometer.
    """
    state[S_ACC_LP:S_ACC_LP + 3] = 0.0
    state[S_ACC_IN:S_ACC_IN + 3] = (0.0, 0.0, GRAVITY_M_S2)  # gravity along the new up
    state[S_REST_GYR_LP:S_REST_GYR_LP + 3] = 0.0
    state[S_REST_ACC_LP:S_REST_ACC_LP + 3] = 0.0
    state[S_REST_LP_INIT] = 0.0
    state[S_REST_T] = 0.0
    state[S_STANCE_T] = 0.0
    state[S_SAT_PENDING] = 0.0
    state[S_SAT_STANCE] = 0.0
    state[S_HAVE_GYR] = 0.0
    state[S_GYR_AGE] = 0.0
    state[S_MAG_AGE] = 0.0
    if orientation is None:
        state[S_INIT] = 0.0
        state[S_REINIT] = 1.0
    else:
        q = np.asarray(orientation, dtype=np.float64).reshape(4)
        state[S_Q:S_Q + 4] = q / np.linalg.norm(q)
        state[S_INIT] = 1.0
        state[S_REINIT] = 0.0


def new_state(initial_orientation: np.ndarray | None = None) -> np.ndarray:
    """A fresh state vector; with ``initial_orientation`` the start-up step is skipped."""
    state = np.zeros(STATE_SIZE)
    state[0] = 1.0
    if initial_orientation is not None:
        q = np.asarray(initial_orientation, dtype=np.float64)
        state[:4] = q / np.linalg.norm(q)
        state[S_INIT] = 1.0
    return state
