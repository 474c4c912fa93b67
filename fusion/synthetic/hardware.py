"""Chip-level models of the suit's sensors: MPU-6050 (gyro + accel) and HMC5883L (mag).

Datasheet facts used (InvenSense PS-MPU-6000A rev 3.4; Honeywell HMC5883L rev E):
- MPU-6050 at FS_SEL=0 / AFS_SEL=0: ±250 °/s at 131 LSB/(°/s), ±2 g at 16384 LSB/g, int16;
  gyro noise 0.005 °/s/√Hz, accel noise 400 µg/√Hz; DLPF_CFG=6: 5 Hz bandwidth;
- HMC5883L at gain 1090 LSB/Ga (±1.3 Ga): 12-bit output in −2048 … 2047, an overflowed axis
  reads −4096; output registers come in X, Z, Y order; 75 Hz maximum continuous rate;
  noise floor ≈ 2 mGa.

The DLPF is modelled as a causal 2nd-order Butterworth low pass with its −3 dB point at the
configured bandwidth. (Its low-frequency group delay is √2/(2π·f_c) ≈ 45 ms at 5 Hz; the
datasheet's 19 ms cannot be met by a 2nd-order filter with a 5 Hz bandwidth.)
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

from fusion.conventions import GRAVITY_M_S2
from fusion.desaturation import butterworth2
from fusion.rotations import FloatArray

__all__ = [
    "ACCEL_LSB_PER_G",
    "GYRO_LSB_PER_DPS",
    "MAG_COUNT_MAX",
    "MAG_COUNT_MIN",
    "MAG_LSB_PER_GAUSS",
    "MAG_OVERFLOW",
    "UT_PER_GAUSS",
    "accel_counts_to_si",
    "butterworth2",
    "causal_filter",
    "gyro_counts_to_si",
    "lowpass2",
    "mag_counts_to_ut",
    "quantise",
]

GYRO_LSB_PER_DPS: Final = 131.0
ACCEL_LSB_PER_G: Final = 16384.0
MAG_LSB_PER_GAUSS: Final = 1090.0
MAG_COUNT_MIN: Final = -2048
MAG_COUNT_MAX: Final = 2047
MAG_OVERFLOW: Final = -4096
UT_PER_GAUSS: Final = 100.0

INT16_MIN: Final = -32768
INT16_MAX: Final = 32767


def _impulse_response(b: FloatArray, a: FloatArray, tol: float = 1e-12,
                      max_len: int = 1 << 16) -> FloatArray:
    h = []
    x1 = x2 = y1 = y2 = 0.0
    for n in range(max_len):
        x0 = 1.0 if n == 0 else 0.0
        y0 = b[0] * x0 + b[1] * x1 + b[2] * x2 - a[1] * y1 - a[2] * y2
        h.append(y0)
        x2, x1, y2, y1 = x1, x0, y1, y0
        if n > 8 and abs(y0) < tol and abs(y1) < tol:
            break
    return np.asarray(h)


def causal_filter(x: FloatArray, kernel: FloatArray) -> FloatArray:
    """Causal FIR ``y[n] = Σ_k kernel[k]·x[n−k]`` along axis 0 (zero history), by FFT."""
    n, m = x.shape[0], kernel.size
    size = 1 << int(np.ceil(np.log2(n + m - 1)))
    xf = np.fft.rfft(x, size, axis=0)
    kf = np.fft.rfft(kernel, size).reshape((-1,) + (1,) * (x.ndim - 1))
    return np.fft.irfft(xf * kf, size, axis=0)[:n]


def lowpass2(x: FloatArray, fs: float, fc: float) -> FloatArray:
    """The DLPF applied causally along axis 0, starting in steady state at ``x[0]``."""
    b, a = butterworth2(fs, fc)
    h = _impulse_response(b, a)
    x0 = x[:1]
    return causal_filter(x - x0, h) + x0


def quantise(x: FloatArray, lsb_per_unit: float, lo: int = INT16_MIN,
             hi: int = INT16_MAX) -> NDArray[np.int16]:
    """Round to counts and clip to the register range."""
    return np.clip(np.rint(x * lsb_per_unit), lo, hi).astype(np.int16)


def gyro_counts_to_si(counts: NDArray[np.integer]) -> FloatArray:
    """MPU-6050 gyro counts (FS_SEL=0) → rad/s."""
    return np.deg2rad(counts.astype(np.float64) / GYRO_LSB_PER_DPS)


def accel_counts_to_si(counts: NDArray[np.integer]) -> FloatArray:
    """MPU-6050 accel counts (AFS_SEL=0) → m/s²."""
    return counts.astype(np.float64) / ACCEL_LSB_PER_G * GRAVITY_M_S2


def mag_counts_to_ut(counts: NDArray[np.integer]) -> FloatArray:
    """HMC5883L counts (gain 1090 LSB/Ga) → µT; overflowed axes (−4096) → NaN."""
    out = counts.astype(np.float64) / MAG_LSB_PER_GAUSS * UT_PER_GAUSS
    return np.where(counts == MAG_OVERFLOW, np.nan, out)
