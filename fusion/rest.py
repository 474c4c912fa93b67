"""Rest detection: the still periods that give paper Eq. 1's gyro offset ω_off, the initial
attitude, the upright posture of the sensor-to-segment alignment, and the heading alignment of a
6-axis reference. Pure numpy; any sample rate; validity masks honoured.
"""

from __future__ import annotations

from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fusion.rotations import FloatArray
from fusion.settings import BRIDGE_MAX_S

__all__ = [
    "DEFAULT_ACC_THRESHOLD_M_S2",
    "DEFAULT_GYR_THRESHOLD_RAD_S",
    "DEFAULT_MAX_GYRO_BIAS_RAD_S",
    "DEFAULT_MIN_DURATION_S",
    "DEFAULT_WINDOW_S",
    "CalibrationError",
    "as_vectors",
    "detect_still",
    "gyro_offset",
    "initial_still_period",
    "still_mask",
    "time_pieces",
    "valid_mask",
]

BoolArray = NDArray[np.bool_]


class CalibrationError(ValueError):
    """The data cannot determine the calibration (too few samples, planar rotation, NaNs)."""

# --- rest detection defaults (MPU-6050 at 200 Hz, DLPF ≈ 42 Hz) -------------------------------
#: Length (s) of the moving window whose statistics decide "still". Recommended 0.2–0.5 s:
#: long enough to average sensor noise, short enough not to bridge brief pauses in gait.
DEFAULT_WINDOW_S = 0.3
#: Gyro threshold (rad/s): RMS of the gyro vector's deviation from its window mean. The
#: MPU-6050's rate noise is ≈ 0.005 °/s/√Hz (≈ 0.1 °/s RMS vector at 42 Hz); quiet standing sways
#: segments by ≲ 1 °/s. Default 0.03 rad/s (1.7 °/s); recommended 0.02–0.05 rad/s.
DEFAULT_GYR_THRESHOLD_RAD_S = 0.03
#: Accelerometer threshold (m/s²): RMS of the accel vector's deviation from its window mean.
#: Noise ≈ 400 µg/√Hz (≈ 0.05 m/s² RMS vector at 42 Hz). Default 0.15; recommended 0.1–0.3 m/s².
DEFAULT_ACC_THRESHOLD_M_S2 = 0.15
#: Largest window-mean gyro norm (rad/s) still attributed to bias rather than to a slow steady
#: rotation (which the deviation test alone cannot see). Factory-trimmed MPU-6050s show a few
#: °/s; default 0.15 rad/s (8.6 °/s); raise it for untrimmed parts (datasheet ZRO ±20 °/s).
DEFAULT_MAX_GYRO_BIAS_RAD_S = 0.15
#: Shortest rest (s) reported. Default 1.0 s: enough samples for a gyro offset to ≈ 0.01 °/s.
DEFAULT_MIN_DURATION_S = 1.0



def as_vectors(a: ArrayLike, name: str, n: int | None = None) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        want = f"({n}, 3)" if n is not None else "(N, 3)"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def valid_mask(data: FloatArray, mask: ArrayLike | None, name: str) -> BoolArray:
    finite = np.all(np.isfinite(data), axis=-1)
    if mask is None:
        return finite
    m = np.asarray(mask, dtype=bool)
    if m.shape != finite.shape:
        raise ValueError(f"{name}: expected shape {finite.shape}, got {m.shape}")
    return m & finite



def _window_sum(x: NDArray[Any], half: int) -> NDArray[Any]:
    """Sum over the centred window ``[i − half, i + half]`` (truncated at the ends)."""
    n = x.shape[0]
    c = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)], axis=0)
    idx = np.arange(n)
    hi = np.minimum(idx + half + 1, n)
    lo = np.maximum(idx - half, 0)
    return c[hi] - c[lo]


def _window_stats(x: FloatArray, valid: BoolArray, half: int) -> tuple[FloatArray, FloatArray,
                                                                       FloatArray]:
    """Windowed (mean vector, RMS deviation from that mean, valid count), ignoring invalid."""
    ref = np.median(x[valid], axis=0) if np.any(valid) else np.zeros(3)
    x0 = np.where(valid[:, None], x - ref, 0.0)  # centring keeps the cumulative sums exact
    cnt = _window_sum(valid.astype(np.float64), half)
    s1 = _window_sum(x0, half)
    s2 = _window_sum(x0 * x0, half)
    safe = np.maximum(cnt, 1.0)[:, None]
    mean = s1 / safe
    var = np.sum(s2 / safe - mean * mean, axis=1)
    return mean + ref, np.sqrt(np.maximum(var, 0.0)), cnt


def still_mask(
    gyr_rad_s: ArrayLike,
    acc_m_s2: ArrayLike,
    time_s: ArrayLike,
    *,
    gyr_threshold_rad_s: float = DEFAULT_GYR_THRESHOLD_RAD_S,
    acc_threshold_m_s2: float = DEFAULT_ACC_THRESHOLD_M_S2,
    window_s: float = DEFAULT_WINDOW_S,
    max_gyro_bias_rad_s: float = DEFAULT_MAX_GYRO_BIAS_RAD_S,
    gyr_valid: ArrayLike | None = None,
    acc_valid: ArrayLike | None = None,
    min_valid_fraction: float = 0.5,
) -> BoolArray:
    """Per-sample rest flag: True where some quiet window (see :func:`detect_still`) covers it.

    The gyro window mean is removed before the deviation test because the offset is unknown
    (that is what the rest is for). A window counts only if at least ``min_valid_fraction`` of
    its samples are valid in both sensors; invalid samples inside a rest are flagged still too
    (consumers must still honour the validity masks).
    """
    t = np.asarray(time_s, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("time_s must be a finite, strictly increasing 1-D array of ≥ 2 samples")
    n = t.size
    gyr = as_vectors(gyr_rad_s, "gyr_rad_s", n)
    acc = as_vectors(acc_m_s2, "acc_m_s2", n)
    gv = valid_mask(gyr, gyr_valid, "gyr_valid")
    av = valid_mask(acc, acc_valid, "acc_valid")
    pieces = time_pieces(t)
    if len(pieces) > 1:  # no window reaches across a gap in time
        out = np.zeros(n, dtype=bool)
        for a, b in pieces:
            if b - a >= 2:
                out[a:b] = still_mask(
                    gyr[a:b], acc[a:b], t[a:b], gyr_threshold_rad_s=gyr_threshold_rad_s,
                    acc_threshold_m_s2=acc_threshold_m_s2, window_s=window_s,
                    max_gyro_bias_rad_s=max_gyro_bias_rad_s, gyr_valid=gv[a:b],
                    acc_valid=av[a:b], min_valid_fraction=min_valid_fraction)
        return out
    dt = float(np.median(np.diff(t)))
    half = max(1, round(0.5 * window_s / dt))
    width = 2 * half + 1
    g_mean, g_dev, g_cnt = _window_stats(gyr, gv, half)
    _, a_dev, a_cnt = _window_stats(acc, av, half)
    need = max(3.0, min_valid_fraction * width)
    quiet = (
        (g_cnt >= need)
        & (a_cnt >= need)
        & (g_dev < gyr_threshold_rad_s)
        & (a_dev < acc_threshold_m_s2)
        & (np.linalg.norm(g_mean, axis=1) < max_gyro_bias_rad_s)
    )
    # Dilate: a quiet window centred at i vouches for all of its samples i−half … i+half.
    covered = _window_sum(quiet.astype(np.float64), half) > 0.5
    return np.asarray(covered, dtype=bool)


def time_pieces(time_s: ArrayLike) -> list[tuple[int, int]]:
    """Sample ranges between the gaps in time longer than the filter bridges
    (:data:`fusion.settings.BRIDGE_MAX_S`): a rest cannot last through a gap, nor a window
    average across one."""
    t = np.asarray(time_s, dtype=np.float64)
    if t.size < 2:
        return [(0, int(t.size))]
    steps = np.diff(t)
    cuts = np.flatnonzero(steps - np.median(steps) > BRIDGE_MAX_S) + 1
    edges = [0, *cuts.tolist(), int(t.size)]
    return list(pairwise(edges))


def _runs(mask: BoolArray) -> list[tuple[int, int]]:
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True))


def detect_still(
    gyr_rad_s: ArrayLike,
    acc_m_s2: ArrayLike,
    time_s: ArrayLike,
    *,
    gyr_threshold_rad_s: float = DEFAULT_GYR_THRESHOLD_RAD_S,
    acc_threshold_m_s2: float = DEFAULT_ACC_THRESHOLD_M_S2,
    min_duration_s: float = DEFAULT_MIN_DURATION_S,
    window_s: float = DEFAULT_WINDOW_S,
    max_gyro_bias_rad_s: float = DEFAULT_MAX_GYRO_BIAS_RAD_S,
    gyr_valid: ArrayLike | None = None,
    acc_valid: ArrayLike | None = None,
) -> list[tuple[int, int]]:
    """Rest intervals as ``(start, stop)`` sample indices (``stop`` exclusive).

    A sample is at rest when a centred window of ``window_s`` around some neighbour has
    - gyro RMS deviation from the window mean < ``gyr_threshold_rad_s`` (bias-insensitive),
    - window-mean gyro norm < ``max_gyro_bias_rad_s`` (rejects slow steady rotation),
    - accel RMS deviation from the window mean < ``acc_threshold_m_s2``;
    runs shorter than ``min_duration_s`` are dropped. NaNs / masked samples are ignored.
    Defaults and recommended ranges: see the module constants ``DEFAULT_*``.
    """
    mask = still_mask(
        gyr_rad_s, acc_m_s2, time_s,
        gyr_threshold_rad_s=gyr_threshold_rad_s, acc_threshold_m_s2=acc_threshold_m_s2,
        window_s=window_s, max_gyro_bias_rad_s=max_gyro_bias_rad_s,
        gyr_valid=gyr_valid, acc_valid=acc_valid,
    )
    t = np.asarray(time_s, dtype=np.float64)
    dt = float(np.median(np.diff(t)))
    out = []
    for a, b in time_pieces(t):
        for start, stop in _runs(mask[a:b]):
            duration = t[a + stop - 1] - t[a + start] + dt
            if duration >= min_duration_s - 1e-9:
                out.append((a + start, a + stop))
    return out


def initial_still_period(
    gyr_rad_s: ArrayLike,
    acc_m_s2: ArrayLike,
    time_s: ArrayLike,
    *,
    max_start_s: float = 1.0,
    min_duration_s: float = DEFAULT_MIN_DURATION_S,
    **kwargs: Any,
) -> tuple[int, int] | None:
    """The first rest if it starts within ``max_start_s`` of the recording and lasts
    ``min_duration_s``; else None (the recording did not begin with the required still stand).

    Other keyword arguments go to :func:`detect_still`.
    """
    t = np.asarray(time_s, dtype=np.float64)
    gyr = np.asarray(gyr_rad_s)
    acc = np.asarray(acc_m_s2)
    gyr_valid = kwargs.pop("gyr_valid", None)
    acc_valid = kwargs.pop("acc_valid", None)
    gv = None if gyr_valid is None else np.asarray(gyr_valid)
    av = None if acc_valid is None else np.asarray(acc_valid)
    # Only the beginning matters: scan a prefix, doubling it while the rest reaches its end
    # (a ten-minute recording is then not scanned whole for its first few seconds).
    span_s = 30.0
    while True:
        stop_at = int(np.searchsorted(t, t[0] + span_s))
        whole = stop_at >= t.size
        end = t.size if whole else stop_at
        rests = detect_still(gyr[:end], acc[:end], t[:end], min_duration_s=min_duration_s,
                             gyr_valid=None if gv is None else gv[:end],
                             acc_valid=None if av is None else av[:end], **kwargs)
        if not rests:
            return None
        start, stop = rests[0]
        if t[start] - t[0] > max_start_s:
            return None
        if whole or stop < end - 1:
            return (start, stop)
        span_s *= 2.0


def gyro_offset(
    gyr_rad_s: ArrayLike,
    still: tuple[int, int],
    *,
    valid: ArrayLike | None = None,
    reject_sigma: float = 5.0,
) -> FloatArray:
    """Paper Eq. 1's ``ω_off``: the mean gyro reading (rad/s) over a rest interval.

    Samples more than ``reject_sigma`` robust SDs (MAD, floored at 2e-4 rad/s ≈ 1.5 LSB at
    ±250 °/s) from the median on any axis are left out first: a detected rest's edges may hold
    a sample or two of motion onset, which would otherwise bias the offset.
    """
    gyr = as_vectors(gyr_rad_s, "gyr_rad_s")
    ok = valid_mask(gyr, valid, "valid")
    start, stop = still
    x = gyr[start:stop][ok[start:stop]]
    if x.shape[0] == 0:
        raise CalibrationError(f"no valid gyro samples in the still interval {still}")
    med = np.median(x, axis=0)
    sd = np.maximum(1.4826 * np.median(np.abs(x - med), axis=0), 2e-4)
    keep = np.all(np.abs(x - med) <= reject_sigma * sd, axis=1)
    return np.asarray(x[keep].mean(axis=0) if np.any(keep) else med, dtype=np.float64)


