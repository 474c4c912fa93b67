"""Gyro desaturation: re-estimate the rate an MPU-6050 lost by clipping *before* its DLPF.

The chip's ADC clips each axis at ±full scale and only then runs the digital low pass
(DLPF_CFG). The output is therefore a smooth signal that under-reports the peak, and the
missing part is spread over ~0.2 s after the clip by the filter. Interpolating the output
across the flagged span ignores that: the span is the filter's smear, not the clip, and long
foot spans make any output-domain guess wild.

Here the pre-filter signal ``u`` is estimated per flagged span (plus margins) and axis by a
regularised output-error least squares: the modelled low pass ``H`` (2nd-order Butterworth
at the output rate with the configured bandwidth, plus its two free initial-state modes)
applied to ``clip(u)`` must match the output, and ``u``'s ``order``-th difference is
penalised. Where ``u`` is clipped the data say nothing about it, so the penalty extrapolates
it from both sides (``order`` 3: a quadratic peak). The clipped set is found by an active-set
iteration (``|u| > full scale``). The output is then corrected by ``H·(u − clip(u))``, the
filtered excess — samples outside the clip's influence are untouched, and an axis that did
not clip is unchanged. The chip's real filter is only similar (the simulator filters at the
1 kHz ADC rate); the fit is a least-squares match, not an exact inversion.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fusion.rotations import FloatArray

__all__ = ["butterworth2", "desaturate_gyro", "flagged_spans"]


def butterworth2(fs: float, fc: float) -> tuple[FloatArray, FloatArray]:
    """Digital 2nd-order Butterworth low pass (bilinear, pre-warped): (b, a) — the model of
    the chip's DLPF here, and the simulated chip's own filter in ``fusion.synthetic``."""
    k = np.tan(np.pi * fc / fs)
    norm = 1.0 / (1.0 + np.sqrt(2.0) * k + k * k)
    b = np.array([k * k, 2.0 * k * k, k * k]) * norm
    a = np.array([1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - np.sqrt(2.0) * k + k * k) * norm])
    return b, a


def _iir(b: FloatArray, a: FloatArray, x: FloatArray, y1: float = 0.0,
         y2: float = 0.0) -> FloatArray:
    """Direct-form filter of ``x`` (zero input history), output history ``y[-1], y[-2]``."""
    y = np.empty_like(x)
    x1 = x2 = 0.0
    for n in range(x.size):
        y0 = b[0] * x[n] + b[1] * x1 + b[2] * x2 - a[1] * y1 - a[2] * y2
        y[n] = y0
        x2, x1, y2, y1 = x1, x[n], y1, y0
    return y


def flagged_spans(valid: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Half-open index ranges of consecutive invalid samples."""
    d = np.diff(np.concatenate([[0], (~valid).astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


class _Model:
    """Convolution and penalty matrices of one window length (cached: spans repeat)."""

    def __init__(self, n: int, b: FloatArray, a: FloatArray, order: int, lam: float) -> None:
        h = _iir(b, a, np.eye(1, n)[0])
        idx = np.arange(n)
        lag = idx[:, None] - idx[None, :]
        self.h = np.where(lag >= 0, h[np.clip(lag, 0, n - 1)], 0.0)
        zero = np.zeros(n)
        self.g = np.stack([_iir(b, a, zero, 1.0, 0.0), _iir(b, a, zero, 0.0, 1.0)], axis=1)
        d = np.diff(np.eye(n), order, axis=0)
        self.p = lam * (d.T @ d)


def _solve(y: FloatArray, m: _Model, clipped: NDArray[np.bool_], level: FloatArray) -> FloatArray:
    """Least-squares ``u`` with ``clip(u) = level`` on ``clipped`` (data-free there)."""
    n = y.size
    a_mat = np.concatenate([m.h * (~clipped)[None, :], m.g], axis=1)
    rhs = y - m.h @ np.where(clipped, level, 0.0)
    lhs = a_mat.T @ a_mat
    lhs[:n, :n] += m.p
    return np.linalg.solve(lhs + 1e-12 * np.eye(n + 2), a_mat.T @ rhs)[:n]


def _fit_axis(y: FloatArray, m: _Model, fs_lim: float, iters: int) -> FloatArray | None:
    """The pre-filter estimate of one axis' window, or None if it never clipped.

    Active set: start unconstrained, then treat ``|u| > full scale`` as clipped (data-free,
    extrapolated by the penalty) until the set stops changing or ``iters`` solves ran.
    """
    n = y.size
    clipped = np.zeros(n, dtype=bool)
    level = np.zeros(n)
    u = np.zeros(n)
    for _ in range(iters):
        u = _solve(y, m, clipped, level)
        new = np.abs(u) > fs_lim
        if np.array_equal(new, clipped):
            break
        clipped = new
        level = np.sign(u) * fs_lim
    if not clipped.any():
        return None
    return u


def desaturate_gyro(gyr: FloatArray, valid: NDArray[np.bool_], rate_hz: float,
                    dlpf_hz: float, full_scale_rad_s: float, *, margin_before_s: float = 0.2,
                    margin_after_s: float = 0.15, order: int = 4, smoothing: float = 0.03,
                    iters: int = 8, max_window_s: float = 3.0) -> FloatArray:
    """Raw gyro rates (rad/s, before bias removal) with each flagged span's clip undone.

    ``valid`` flags the samples the clipping changed; each span is widened by the margins
    (the clip precedes its smear). Returns a copy; unflagged recordings come back equal.
    A window longer than ``max_window_s`` (clipping that never lets go, e.g. running with a
    ±250 °/s gyro) is left as measured: the dense solve grows with its length cubed, and a
    smooth extrapolation over seconds would be a guess.
    """
    out = np.array(gyr, dtype=np.float64, copy=True)
    spans = flagged_spans(np.asarray(valid, bool))
    if not spans:
        return out
    total = out.shape[0]
    b, a = butterworth2(rate_hz, dlpf_hz)
    pre, post = round(margin_before_s * rate_hz), round(margin_after_s * rate_hz)
    tail = round(0.5 * rate_hz)
    windows: list[list[int]] = []
    for s0, s1 in spans:
        w0, w1 = max(0, s0 - pre), min(total, s1 + post)
        if windows and w0 <= windows[-1][1]:
            windows[-1][1] = w1
        else:
            windows.append([w0, w1])
    models: dict[int, _Model] = {}
    for w0, w1 in windows:
        n = w1 - w0
        if n < order + 4 or n > max_window_s * rate_hz:
            continue
        if n not in models:
            models[n] = _Model(n, b, a, order, smoothing)
        m = models[n]
        for ax in range(out.shape[1]):
            y = gyr[w0:w1, ax]
            if not np.all(np.isfinite(y)) or np.max(np.abs(y)) < 0.5 * full_scale_rad_s:
                continue
            u = _fit_axis(np.asarray(y, float), m, full_scale_rad_s, iters)
            if u is None:
                continue
            excess = u - np.clip(u, -full_scale_rad_s, full_scale_rad_s)
            e1 = min(total, w1 + tail)
            ext = np.zeros(e1 - w0)
            ext[:n] = excess
            out[w0:e1, ax] += _iir(b, a, ext)
    return out
