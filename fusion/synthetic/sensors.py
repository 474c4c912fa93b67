"""Sensor profiles, per-module hardware constants and the measurement models.

Magnetometer model (units µT, sensor axes)::

    m = soft_iron @ (R_sᵀ · b_earth) + hard_iron + noise

so ``soft_iron⁻¹ (m − hard_iron)`` rotated to the earth frame gives back ``b_earth``.

Profiles:

- ``ideal``: exact kinematics, no bias, noise, iron, filtering or lag;
- ``clean``: constant gyro bias (0.5–2 °/s per axis), white noise at the datasheet densities,
  hard iron (5–30 µT) and soft iron (symmetric, ±5 % diagonal, ±3 % off-diagonal), 0.2 µT
  magnetometer noise; every channel at the full output rate, no saturation, no lag;
- ``paper_hardware``: ``clean`` run through the chip: 1 kHz ADC that clips at ±250 °/s and
  ±2 g, 5 Hz DLPF, decimation to the output rate, int16 counts; HMC5883L updating at 75 Hz
  (stale samples repeat and are marked invalid), 12-bit counts with overflow = −4096.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Final

import numpy as np
from numpy.typing import NDArray

from fusion.conventions import GRAVITY_M_S2
from fusion.rotations import FloatArray
from fusion.synthetic import hardware as hw
from fusion.synthetic.seeding import Stream, rng_for

__all__ = [
    "PROFILES",
    "ImuSamples",
    "MagSamples",
    "ModuleHardware",
    "SensorProfile",
    "draw_hardware",
    "get_profile",
    "magnetometer_schedule",
    "measure_imu",
    "measure_mag",
]

GYRO_RANGE_DPS: Final = 250.0
ACCEL_RANGE_G: Final = 2.0
MAG_RANGE_GAUSS: Final = 1.3
#: A sample is flagged saturated when ADC clipping moved it by more than this share of full
#: scale (2.5 °/s, 0.02 g): the DLPF smears a clipped peak over the following samples.
CLIP_TOLERANCE: Final = 0.01


@dataclass(frozen=True)
class SensorProfile:
    """What the synthetic modules get wrong, and how."""

    name: str
    gyro_bias: bool = False
    gyro_noise_dps_rthz: float = 0.0
    accel_noise_ug_rthz: float = 0.0
    mag_noise_ut: float = 0.0
    iron: bool = False
    adc_rate_hz: float | None = None   # internal rate of the ADC → DLPF path
    dlpf_hz: float | None = None
    saturate: bool = False
    quantise: bool = False
    mag_rate_hz: float | None = None   # None: a fresh magnetometer value every sample
    ref_yaw_drift: bool = False
    ref_tilt_noise_deg: float = 0.0
    ref_tilt_tau_s: float = 0.5
    ref_lag_s: float = 0.0


_CLEAN: Final = SensorProfile(
    name="clean", gyro_bias=True, gyro_noise_dps_rthz=0.005, accel_noise_ug_rthz=400.0,
    mag_noise_ut=0.2, iron=True, ref_yaw_drift=True, ref_tilt_noise_deg=0.3)

PROFILES: Final[dict[str, SensorProfile]] = {
    "ideal": SensorProfile(name="ideal"),
    "clean": _CLEAN,
    "paper_hardware": replace(_CLEAN, name="paper_hardware", adc_rate_hz=1000.0, dlpf_hz=5.0,
                              saturate=True, quantise=True, mag_rate_hz=75.0, ref_lag_s=0.02),
}


def get_profile(profile: str | SensorProfile) -> SensorProfile:
    if isinstance(profile, SensorProfile):
        return profile
    try:
        return PROFILES[profile]
    except KeyError:
        raise ValueError(f"profile must be one of {sorted(PROFILES)}, got {profile!r}") from None


@dataclass(frozen=True)
class ModuleHardware:
    """Seeded constants of one physical module, identical across protocols for a seed.

    ``mount_misalignment`` is a rotation vector whose norm is the fraction (0–1) of the
    segment's maximum misalignment (see :mod:`fusion.synthetic.mounting`).
    ``mag_phase`` places the HMC5883L's conversions within its period.
    """

    module: str
    gyro_bias_rad_s: FloatArray
    hard_iron_ut: FloatArray
    soft_iron: FloatArray
    mount_misalignment: FloatArray
    ref_heading_offset_rad: float
    ref_yaw_drift_rad_s: float
    mag_phase: float

    def applied(self, profile: SensorProfile) -> ModuleHardware:
        """The constants this profile actually applies (zero bias / no iron when ideal)."""
        bias = self.gyro_bias_rad_s if profile.gyro_bias else np.zeros(3)
        hard = self.hard_iron_ut if profile.iron else np.zeros(3)
        soft = self.soft_iron if profile.iron else np.eye(3)
        drift = self.ref_yaw_drift_rad_s if profile.ref_yaw_drift else 0.0
        return replace(self, gyro_bias_rad_s=bias, hard_iron_ut=hard, soft_iron=soft,
                       ref_yaw_drift_rad_s=drift)


def _unit(rng: np.random.Generator) -> FloatArray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def draw_hardware(seed: int, module: str) -> ModuleHardware:
    """Per-module constants from the module's own hardware stream (fixed draw order)."""
    rng = rng_for(seed, Stream.HARDWARE, module)
    bias_dps = rng.uniform(0.5, 2.0, 3) * rng.choice([-1.0, 1.0], 3)
    hard = _unit(rng) * rng.uniform(5.0, 30.0)
    soft = np.eye(3) + np.diag(rng.uniform(-0.05, 0.05, 3))
    off = rng.uniform(-0.03, 0.03, 3)
    soft[0, 1] = soft[1, 0] = off[0]
    soft[0, 2] = soft[2, 0] = off[1]
    soft[1, 2] = soft[2, 1] = off[2]
    mis = _unit(rng) * rng.uniform(0.0, 1.0)
    heading = rng.uniform(-np.pi, np.pi)
    drift = np.deg2rad(rng.uniform(0.5, 1.0) / 60.0) * rng.choice([-1.0, 1.0])
    return ModuleHardware(module=module, gyro_bias_rad_s=np.deg2rad(bias_dps),
                          hard_iron_ut=hard, soft_iron=soft, mount_misalignment=mis,
                          ref_heading_offset_rad=float(heading),
                          ref_yaw_drift_rad_s=float(drift), mag_phase=float(rng.uniform()))


@dataclass(frozen=True)
class ImuSamples:
    """Gyro and accelerometer output at the output rate (counts only when quantised)."""

    gyr_rad_s: FloatArray
    acc_m_s2: FloatArray
    gyr_valid: NDArray[np.bool_]
    acc_valid: NDArray[np.bool_]
    gyro_counts: NDArray[np.int16] | None
    accel_counts: NDArray[np.int16] | None


def _white(rng: np.random.Generator, shape: tuple[int, ...], density: float,
           fs: float) -> FloatArray:
    """White noise of a one-sided density (unit/√Hz) sampled at fs: σ = density·√(fs/2)."""
    return rng.standard_normal(shape) * density * np.sqrt(0.5 * fs)


def _chip_path(x: FloatArray, full_scale: float, profile: SensorProfile,
               fs: float, decimation: int) -> tuple[FloatArray, NDArray[np.bool_]]:
    """ADC clipping → DLPF → decimation; invalid where clipping changed the output noticeably."""
    clipped = np.clip(x, -full_scale, full_scale) if profile.saturate else x
    if profile.dlpf_hz is not None:
        y = hw.lowpass2(clipped, fs, profile.dlpf_hz)
        y_free = hw.lowpass2(x, fs, profile.dlpf_hz) if profile.saturate else y
    else:
        y, y_free = clipped, x
    sl = slice(decimation - 1, None, decimation)
    y, y_free = y[sl], y_free[sl]
    valid = np.all(np.abs(y - y_free) <= CLIP_TOLERANCE * full_scale, axis=-1)
    return y, valid


def measure_imu(omega: FloatArray, force: FloatArray, hwc: ModuleHardware,
                profile: SensorProfile, rng: np.random.Generator, fs: float,
                decimation: int = 1) -> ImuSamples:
    """Gyro (rad/s) and accelerometer (m/s²) samples from the true ω and specific force.

    Inputs are on the internal grid of rate ``fs``; every ``decimation``-th sample (the last
    of each group) is output. Noise is drawn gyro first, then accelerometer.
    """
    gyro = omega + hwc.gyro_bias_rad_s
    if profile.gyro_noise_dps_rthz > 0.0:
        gyro = gyro + _white(rng, omega.shape, np.deg2rad(profile.gyro_noise_dps_rthz), fs)
    acc = force.copy()
    if profile.accel_noise_ug_rthz > 0.0:
        acc = acc + _white(rng, force.shape, profile.accel_noise_ug_rthz * 1e-6 * GRAVITY_M_S2,
                           fs)
    g_lsb = np.rad2deg(hw.GYRO_LSB_PER_DPS)  # counts per rad/s
    a_lsb = hw.ACCEL_LSB_PER_G / GRAVITY_M_S2  # counts per m/s²
    gyro, g_ok = _chip_path(gyro, np.deg2rad(GYRO_RANGE_DPS), profile, fs, decimation)
    acc, a_ok = _chip_path(acc, ACCEL_RANGE_G * GRAVITY_M_S2, profile, fs, decimation)
    g_counts = a_counts = None
    if profile.quantise:
        g_counts = hw.quantise(gyro, g_lsb)
        a_counts = hw.quantise(acc, a_lsb)
        g_ok &= ~np.any((g_counts == hw.INT16_MIN) | (g_counts == hw.INT16_MAX), axis=-1)
        a_ok &= ~np.any((a_counts == hw.INT16_MIN) | (a_counts == hw.INT16_MAX), axis=-1)
        gyro = hw.gyro_counts_to_si(g_counts)
        acc = hw.accel_counts_to_si(a_counts)
    return ImuSamples(gyr_rad_s=gyro, acc_m_s2=acc, gyr_valid=g_ok, acc_valid=a_ok,
                      gyro_counts=g_counts, accel_counts=a_counts)


def magnetometer_schedule(t_out: FloatArray, rate_hz: float | None,
                          phase: float) -> tuple[FloatArray, NDArray[np.intp], NDArray[np.bool_]]:
    """Conversion times, which conversion each output sample holds, and which are fresh.

    The first conversion happens within one period before ``t_out[0]`` (at ``phase`` of it).
    """
    n = t_out.size
    if rate_hz is None:
        return t_out, np.arange(n), np.ones(n, dtype=bool)
    period = 1.0 / rate_hz
    t0 = t_out[0] - (1.0 - phase) * period
    idx = np.floor((t_out - t0) / period + 1e-9).astype(np.intp)
    t_meas = t0 + np.arange(int(idx[-1]) + 1) * period
    fresh = np.concatenate([[True], np.diff(idx) > 0])
    return t_meas, idx, fresh


@dataclass(frozen=True)
class MagSamples:
    """Magnetometer held at the output rate: µT (NaN on overflow) and validity."""

    mag_ut: FloatArray
    mag_valid: NDArray[np.bool_]
    counts: NDArray[np.int16] | None


def measure_mag(field_sensor_ut: FloatArray, idx: NDArray[np.intp], fresh: NDArray[np.bool_],
                hwc: ModuleHardware, profile: SensorProfile,
                rng: np.random.Generator) -> MagSamples:
    """``soft_iron @ b_s + hard_iron + noise`` at each conversion, held to the output grid."""
    m = field_sensor_ut @ hwc.soft_iron.T + hwc.hard_iron_ut
    if profile.mag_noise_ut > 0.0:
        m = m + rng.standard_normal(m.shape) * profile.mag_noise_ut
    counts = None
    if profile.quantise:
        raw = np.rint(m / hw.UT_PER_GAUSS * hw.MAG_LSB_PER_GAUSS)
        over = (raw < hw.MAG_COUNT_MIN) | (raw > hw.MAG_COUNT_MAX)
        counts = np.where(over, hw.MAG_OVERFLOW, raw).astype(np.int16)
        m = hw.mag_counts_to_ut(counts)
        counts = counts[idx]
    held = m[idx]
    return MagSamples(mag_ut=held, mag_valid=fresh & np.all(np.isfinite(held), axis=-1),
                      counts=counts)
