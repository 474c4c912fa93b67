"""One module's orientation from arrays: the public convenience over the filter object.

It adds what a batch analysis can know and a live one cannot yet: the initial still period
(detected automatically) gives Eq. 1's gyro offset and the starting orientation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from fusion import kernel
from fusion.desaturation import desaturate_gyro
from fusion.filter import DoubleStageFilter, FilterDiagnostics, FusionParams
from fusion.gaps import (
    REINIT_WINDOW_S,
    Gap,
    field_azimuth,
    find_gaps,
    reinit_orientation,
    segments,
)
from fusion.recording import ModuleSignals
from fusion.rest import detect_still, initial_still_period, time_pieces
from fusion.rotations import (
    FloatArray,
    quat_conjugate,
    quat_from_acc_mag,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
)
from fusion.settings import FilterSettings

__all__ = ["ModuleEstimate", "estimate_module", "estimate_orientation", "still_field"]


@dataclass(frozen=True)
class ModuleEstimate:
    """Orientation of one module plus what it rests on."""

    quat: FloatArray
    diagnostics: FilterDiagnostics
    still: tuple[int, int] | None
    gyro_offset_rad_s: FloatArray
    #: the module's gaps in time (:mod:`fusion.gaps`), bridged or re-initialised after
    gaps: tuple[Gap, ...] = ()


def _as_params(params: FusionParams | FilterSettings | None) -> FusionParams:
    if params is None:
        return FusionParams()
    if isinstance(params, FilterSettings):
        return FusionParams(settings=params)
    return params


def _intervals(n: int, rate_hz: float | None, timestamps: Any) -> tuple[FloatArray, FloatArray]:
    if timestamps is not None:
        t = np.asarray(timestamps, dtype=np.float64).reshape(-1)
        if t.size != n:
            raise ValueError(f"timestamps has {t.size} samples, data has {n}")
        if n > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("timestamps must be strictly increasing")
    else:
        if rate_hz is None or not rate_hz > 0:
            raise ValueError("give rate_hz > 0 or timestamps")
        t = np.arange(n) / float(rate_hz)
    # the first sample has no interval before it: the initial orientation is its own
    return t, np.concatenate([[0.0], np.diff(t)])


def _mean_vector(a: FloatArray, ok: np.ndarray) -> FloatArray | None:
    sel = a[ok & np.all(np.isfinite(a), axis=1)]
    return sel.mean(axis=0) if len(sel) else None


def still_field(mag: FloatArray, ok: np.ndarray, a_mean: FloatArray) -> tuple[float, float] | None:
    """Reference field of a still period for the disturbance rejection: (mean norm, dip in
    degrees, positive down) of the calibrated ``mag`` rows marked ``ok``, the dip against
    the mean specific force ``a_mean`` (gravity, when still). ``None`` without samples."""
    sel = mag[ok & np.all(np.isfinite(mag), axis=1)]
    if not len(sel):
        return None
    m_mean = sel.mean(axis=0)
    na, nm = float(np.linalg.norm(a_mean)), float(np.linalg.norm(m_mean))
    if not na > 0.0 or not nm > 0.0:
        return None
    up_part = float(np.dot(a_mean, m_mean)) / (na * nm)
    dip = float(np.degrees(np.arcsin(np.clip(-up_part, -1.0, 1.0))))
    return float(np.mean(np.linalg.norm(sel, axis=1))), dip


#: The end of a detected rest is where motion first exceeds the detector's thresholds; the
#: slow onset before it would leak into the Eq. 1 offset (≈ 0.04 °/s measured on the synthetic
#: walk, 0.35° of drift over ten steps). The averages skip this much of the rest's end.
ONSET_MARGIN_S = 0.5


def _settled(still: tuple[int, int] | None, time_s: FloatArray) -> tuple[int, int] | None:
    """The still period without its last ``ONSET_MARGIN_S`` (kept whole if that leaves <1 s)."""
    if still is None:
        return None
    s0, s1 = still
    cut = int(np.searchsorted(time_s, time_s[s1 - 1] - ONSET_MARGIN_S))
    return (s0, cut) if time_s[max(cut - 1, s0)] - time_s[s0] >= 1.0 else still


def _longest_rest(gyr: FloatArray, acc: FloatArray, time_s: FloatArray, g_ok: np.ndarray,
                  a_ok: np.ndarray) -> tuple[int, int] | None:
    """Without an initial stand (a module that fidgeted in it, a capture started mid-walk) the
    gyro offset (Eq. 1) still needs a rest: the longest one anywhere, settled."""
    if gyr.shape[0] < 2:
        return None
    rests = detect_still(gyr, acc, time_s, gyr_valid=g_ok, acc_valid=a_ok)
    if not rests:
        return None
    return _settled(max(rests, key=lambda r: r[1] - r[0]), time_s)


#: Shortest rest (s) a start without an initial stand may take its orientation from.
START_REST_MIN_S = 0.3


def _start_from_first_rest(gyr: FloatArray, acc: FloatArray, mag: FloatArray | None,
                           time_s: FloatArray, dt: FloatArray, g_ok: np.ndarray,
                           a_ok: np.ndarray, m_ok: np.ndarray | None, params: FusionParams,
                           offset: FloatArray) -> FloatArray | None:
    """No initial stand: the first rest's orientation carried back to sample 0 (batch only),
    or None (the filter then starts from its first sample, as a stream must)."""
    if gyr.shape[0] < 2:
        return None
    # a short rest does for an orientation (not for Eq. 1's offset): the nearer the start,
    # the less gyro drift the carry back collects
    rests = detect_still(gyr, acc, time_s, gyr_valid=g_ok, acc_valid=a_ok,
                         min_duration_s=START_REST_MIN_S)
    if not rests:
        return None
    r0, r1 = rests[0]
    a_mean = _mean_vector(acc[r0:r1], a_ok[r0:r1])
    if a_mean is None:
        return None
    m_mean = None
    if mag is not None and m_ok is not None:
        cal = mag if params.calibration is None else params.calibration.apply_mag(mag)
        m_mean = _mean_vector(np.asarray(cal[r0:r1]), m_ok[r0:r1])
        if m_mean is None:
            return None
    return _back_from_rest(gyr, g_ok, dt, (r0, r1), quat_from_acc_mag(a_mean, m_mean), offset)


def _ordered_product(q: FloatArray) -> FloatArray:
    """``q[0] ⊗ q[1] ⊗ … ⊗ q[n−1]`` by pairwise reduction (order kept, log₂ n numpy steps)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[0] == 0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    while q.shape[0] > 1:
        if q.shape[0] % 2:
            q = np.concatenate([q, [[1.0, 0.0, 0.0, 0.0]]])
        q = quat_normalize(quat_multiply(q[0::2], q[1::2]))
    return np.asarray(q[0], dtype=np.float64)


def _back_from_rest(gyr: FloatArray, g_ok: np.ndarray, dt: FloatArray, rest: tuple[int, int],
                    q_rest: FloatArray, offset: FloatArray) -> FloatArray:
    """The orientation at sample 0 of a recording that began in motion: the rest's
    orientation (gravity + field) carried back to the start by the bias-free gyro.

    Why: started from one sample taken mid-stride, the filter needs 5–10 s to pull a 30°
    inclination error back (the synthetic walk started 4 s in: knee flexion 29° off for the
    first seconds); the gyro carried back over seconds errs by the bias residue × time."""
    k = rest[0]
    w = np.where(g_ok[1:k + 1, None], gyr[1:k + 1] - offset, 0.0)
    w = np.nan_to_num(w)
    inc = quat_from_rotvec(w * dt[1:k + 1, None])
    return np.asarray(quat_normalize(quat_multiply(q_rest, quat_conjugate(_ordered_product(
        inc)))), dtype=np.float64)


def _desaturated(gyr: FloatArray, g_ok: np.ndarray, time_s: FloatArray,
                 params: FusionParams) -> FloatArray:
    """Extension 5 on the raw rates (the ADC clips before any bias removal), when it is on,
    the chip's DLPF and range are known and some sample is flagged; the flags stay, so
    extension 4 still re-learns the inclination at the next stance."""
    smoothing = params.settings.gyro_desaturation_smoothing
    sensor = params.sensor
    if (smoothing <= 0.0 or sensor is None or sensor.dlpf_hz is None
            or sensor.gyro_range_dps is None or g_ok.all() or gyr.shape[0] < 2):
        return gyr
    rate = 1.0 / float(np.median(np.diff(time_s)))
    if not sensor.dlpf_hz < 0.4 * rate:  # no low pass worth inverting below Nyquist
        return gyr
    out = gyr.copy()
    for a, b in time_pieces(time_s):  # the chip's low pass does not run through a gap
        if b - a >= 2 and not g_ok[a:b].all():
            out[a:b] = desaturate_gyro(gyr[a:b], g_ok[a:b], rate, sensor.dlpf_hz,
                                       np.radians(sensor.gyro_range_dps), smoothing=smoothing)
    return out


def estimate_arrays(gyr: Any, acc: Any, mag: Any, time_s: FloatArray, dt: FloatArray,
                    params: FusionParams, *, gyr_valid: Any = None, acc_valid: Any = None,
                    mag_valid: Any = None) -> ModuleEstimate:
    """The batch analysis of one module on arrays (see :func:`estimate_orientation`)."""
    gyr = np.ascontiguousarray(gyr, dtype=np.float64)
    acc = np.ascontiguousarray(acc, dtype=np.float64)
    n = gyr.shape[0]
    g_ok = np.all(np.isfinite(gyr), 1) if gyr_valid is None else np.asarray(gyr_valid, bool)
    gyr = _desaturated(gyr, g_ok, time_s, params)
    a_ok = np.all(np.isfinite(acc), 1) if acc_valid is None else np.asarray(acc_valid, bool)
    still = _settled(initial_still_period(gyr, acc, time_s, gyr_valid=g_ok, acc_valid=a_ok),
                     time_s)

    offset: Any = params.gyro_offset_rad_s
    if isinstance(offset, str) and offset == "auto":
        cal_off = None if params.calibration is None else params.calibration.gyro_offset_rad_s
        rest = still if still is not None else _longest_rest(gyr, acc, time_s, g_ok, a_ok)
        if rest is not None and (still is not None or cal_off is None):
            s0, s1 = rest
            offset = _mean_vector(gyr[s0:s1], g_ok[s0:s1])
        else:
            offset = cal_off
    elif isinstance(offset, str):
        raise ValueError(f"gyro_offset_rad_s must be 'auto', None or a 3-vector, not {offset}")
    offset_arr = np.zeros(3) if offset is None else np.asarray(offset, float).reshape(3)

    mag_arr = None if mag is None else np.ascontiguousarray(mag, dtype=np.float64)
    m_ok = None
    if mag_arr is not None:
        m_ok = (np.all(np.isfinite(mag_arr), 1) if mag_valid is None
                else np.asarray(mag_valid, bool))
    q_init = params.initial_orientation
    settled_start = False
    mag_ref = None
    if still is not None:
        s0, s1 = still
        a_mean = _mean_vector(acc[s0:s1], a_ok[s0:s1])
        m_mean = None
        if mag_arr is not None and m_ok is not None:
            cal = mag_arr if params.calibration is None else params.calibration.apply_mag(mag_arr)
            m_mean = _mean_vector(np.asarray(cal[s0:s1]), m_ok[s0:s1])
            if params.settings.mag_rejection and a_mean is not None and m_mean is not None:
                mag_ref = still_field(np.asarray(cal[s0:s1]), m_ok[s0:s1], a_mean)
        if q_init is None and a_mean is not None and (mag_arr is None or m_mean is not None):
            q_init = quat_from_acc_mag(a_mean, m_mean)
    elif q_init is None and isinstance(params.gyro_offset_rad_s, str):
        q_init = _start_from_first_rest(gyr, acc, mag_arr, time_s, dt, g_ok, a_ok, m_ok,
                                        params, offset_arr)
        settled_start = q_init is not None
    cal_rec = params.calibration
    if cal_rec is not None and cal_rec.field_norm is not None and cal_rec.dip_deg is not None:
        mag_ref = None  # the calibration record's reference wins (the filter takes it)

    filt = DoubleStageFilter(params.settings, params.calibration, gyro_offset_rad_s=offset_arr,
                             initial_orientation=q_init, use_magnetometer=mag_arr is not None,
                             mag_reference=mag_ref, settled_start=settled_start)
    gaps = tuple(find_gaps(time_s, gyr, bridge_max_s=params.settings.gap_bridge_max_s))
    if not any(g.reinitialised for g in gaps):
        q = filt.update(gyr, acc, mag_arr, dt, gyr_valid=g_ok, acc_valid=a_ok, mag_valid=m_ok)
        return ModuleEstimate(q.reshape(n, 4), filt.diagnostics, still, offset_arr, gaps)
    # after each long gap the filter starts afresh, from the next seconds' mean force and
    # field (the kernel alone would start from one sample: see fusion.gaps)
    cal_mag = None if mag_arr is None or params.calibration is None \
        else np.asarray(params.calibration.apply_mag(mag_arr))
    q = np.empty((n, 4))
    flags = np.empty(n, np.uint8)
    prev = 0
    for a, b in segments(n, gaps):
        d = dt[a:b]
        if a > 0:
            field = mag_arr if cal_mag is None else cal_mag
            azimuth = None
            if field is not None and m_ok is not None:
                w0 = max(prev, int(np.searchsorted(time_s, time_s[a - 1] - REINIT_WINDOW_S)))
                azimuth = field_azimuth(q[w0:a], field[w0:a], m_ok[w0:a], time_s[w0:a])
            q_re = reinit_orientation(
                filt, gyr, acc, field, time_s, dt, a, b, gyr_valid=g_ok, acc_valid=a_ok,
                mag_valid=m_ok, held=filt.state.orientation, azimuth_before=azimuth)
            if q_re is not None:
                filt.reinitialise(q_re)
                d = d.copy()
                d[0] = 0.0
        q[a:b] = filt.update(gyr[a:b], acc[a:b], None if mag_arr is None else mag_arr[a:b],
                             d, gyr_valid=g_ok[a:b], acc_valid=a_ok[a:b],
                             mag_valid=None if m_ok is None else m_ok[a:b])
        flags[a:b] = filt.diagnostics.flags
        if a > 0:
            flags[a] |= kernel.F_GAP
        prev = a
    return ModuleEstimate(q, FilterDiagnostics(flags), still, offset_arr, gaps)


def estimate_orientation(gyr: Any, acc: Any, mag: Any, rate_hz: float | None,
                         params: FusionParams | FilterSettings | None = None, *,
                         timestamps: Any = None) -> FloatArray:
    """Orientation of one module, (N,4) ``[w,x,y,z]`` sensor → ENU.

    Args:
        gyr: (N,3) angular rate, rad/s.
        acc: (N,3) specific force, m/s².
        mag: (N,3) magnetic field in any consistent unit, or ``None`` for the 6-axis form
            (heading then arbitrary: it starts from the sensor's y axis as north).
        rate_hz: sampling rate; ignored when ``timestamps`` (s) are given.
        params: :class:`FilterSettings` or :class:`FusionParams` (settings, calibration
            record, gyro offset, initial orientation).
    """
    p = _as_params(params)
    gyr_arr = np.asarray(gyr, dtype=np.float64)
    if gyr_arr.ndim != 2 or gyr_arr.shape[1] != 3:
        raise ValueError(f"gyr must be (N, 3), got {gyr_arr.shape}")
    t, dt = _intervals(gyr_arr.shape[0], rate_hz, timestamps)
    return estimate_arrays(gyr_arr, acc, mag, t, dt, p).quat


def estimate_module(signals: ModuleSignals,
                    params: FusionParams | FilterSettings | None = None) -> ModuleEstimate:
    """Orientation of one module of a :class:`~fusion.recording.Recording`, masks honoured."""
    p = _as_params(params)
    if signals.gyr_increment_rad is not None and p.settings.gyro_samples != "interval_mean":
        p = replace(p, settings=replace(p.settings, gyro_samples="interval_mean"))
    if signals.gyr_increment_rad is not None:
        # increments integrate the DLPF output over a frame: the desaturation's model of
        # point samples of that output does not hold for them
        p = replace(p, sensor=None)
    gyr = signals.gyro_rates()
    acc = signals.specific_force()
    if gyr is None or acc is None:
        raise ValueError(f"{signals.module}: the fusion needs gyroscope and accelerometer data")
    dt = signals.intervals_s().copy()
    dt[0] = 0.0  # the initial orientation is that of the first sample
    return estimate_arrays(gyr, acc, signals.mag, signals.time_s, dt, p,
                           gyr_valid=signals.gyr_valid, acc_valid=signals.acc_valid,
                           mag_valid=signals.mag_valid)
