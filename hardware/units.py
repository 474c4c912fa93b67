"""Counts ↔ SI for the ASMS module block, in one place, from the device's configuration frame.

Sensor figures (datasheets):

- MPU-6050 gyro: LSB/(°/s) = 32 768 / full scale: 131 at ±250, 65.5 at ±500, 32.8 at ±1000,
  16.4 at ±2000 (the datasheet rounds 32.768 and 16.384).
- MPU-6050 accel: LSB/g = 32 768 / full scale: 16 384 at ±2 g, 8192, 4096, 2048 at ±16 g.
- MPU-6050 DLPF_CFG 0 … 6: accel bandwidth 260, 184, 94, 44, 21, 10, 5 Hz; gyro 256, 188,
  98, 42, 20, 10, 5 Hz.
- HMC5883L gain GN 0 … 7: 1370, 1090, 820, 660, 440, 390, 330, 230 LSB/Ga for the recommended
  ranges ±0.88, 1.3, 1.9, 2.5, 4.0, 4.7, 5.6, 8.1 Ga; data rate DO 0 … 6: 0.75, 1.5, 3, 7.5,
  15, 30, 75 Hz. Output 12-bit two's complement −2048 … 2047 per axis; −4096 marks an ADC
  overflow of that axis, which makes the whole sample invalid. Registers come X, Z, Y.
- The magnetometer sits on its own axes; the configuration's axis map (signed, 1-based, per
  IMU axis) turns its x, y, z into the IMU's sensor axes, so all three sensors share one frame.

LIVE increments: Δθ LSB 2⁻¹⁵ rad, Δv LSB 2⁻¹² m/s; DMP quaternion q14 (16 384 = 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.frames import (
    DELTA_ANGLE_LSB_RAD,
    DELTA_VELOCITY_LSB_M_S,
    N_MODULES,
    QUAT_Q14_ONE,
    DataFrame,
    DeviceConfig,
    Frame,
    FrameType,
    Status,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

STANDARD_GRAVITY: Final = 9.80665  # m/s² per g
UT_PER_GAUSS: Final = 100.0
INT16_MIN: Final = -32768
INT16_MAX: Final = 32767

GYRO_RANGES_DPS: Final = (250, 500, 1000, 2000)
ACCEL_RANGES_G: Final = (2, 4, 8, 16)
DLPF_ACCEL_BANDWIDTH_HZ: Final = (260, 184, 94, 44, 21, 10, 5)
DLPF_GYRO_BANDWIDTH_HZ: Final = (256, 188, 98, 42, 20, 10, 5)
MAG_LSB_PER_GAUSS: Final = (1370, 1090, 820, 660, 440, 390, 330, 230)
MAG_RANGE_GAUSS: Final = (0.88, 1.3, 1.9, 2.5, 4.0, 4.7, 5.6, 8.1)
MAG_RATE_HZ: Final = (0.75, 1.5, 3.0, 7.5, 15.0, 30.0, 75.0)
MAG_MIN: Final = -2048
MAG_MAX: Final = 2047
MAG_OVERFLOW: Final = -4096
#: Column order that turns register order (X, Z, Y) into (x, y, z); it is its own inverse.
XZY_TO_XYZ: Final = (0, 2, 1)
QUAT_FORMAT_Q14: Final = 0


# ------------------------------------------------------------------------- look-up tables

def _lookup(table: tuple[float, ...], code: int, what: str) -> float:
    if not isinstance(code, int) or not 0 <= code < len(table):
        raise ValueError(f"{what} code {code!r} is not 0 … {len(table) - 1}")
    return table[code]


def gyro_lsb_per_dps(range_dps: int) -> float:
    """Counts per °/s at full scale ±``range_dps``."""
    if range_dps not in GYRO_RANGES_DPS:
        raise ValueError(f"gyro full scale ±{range_dps} °/s is not one of {GYRO_RANGES_DPS}")
    return 32768.0 / range_dps


def accel_lsb_per_g(range_g: int) -> float:
    """Counts per g at full scale ±``range_g``."""
    if range_g not in ACCEL_RANGES_G:
        raise ValueError(f"accel full scale ±{range_g} g is not one of {ACCEL_RANGES_G}")
    return 32768.0 / range_g


def mag_lsb_per_gauss(gain_code: int) -> float:
    return _lookup(MAG_LSB_PER_GAUSS, gain_code, "HMC5883L gain GN")


def mag_range_gauss(gain_code: int) -> float:
    return _lookup(MAG_RANGE_GAUSS, gain_code, "HMC5883L gain GN")


def mag_rate_hz(rate_code: int) -> float:
    return _lookup(MAG_RATE_HZ, rate_code, "HMC5883L data rate DO")


def dlpf_bandwidth_hz(dlpf_cfg: int, sensor: Literal["accel", "gyro"] = "accel") -> float:
    """MPU-6050 low-pass bandwidth for DLPF_CFG (the accel and gyro figures differ slightly)."""
    table = DLPF_ACCEL_BANDWIDTH_HZ if sensor == "accel" else DLPF_GYRO_BANDWIDTH_HZ
    return _lookup(table, dlpf_cfg, "MPU-6050 DLPF_CFG")


def mag_axis_matrix(axis_map: Sequence[int]) -> IntArray:
    """The signed permutation M with ``imu = M @ mag_xyz`` for a signed 1-based axis map."""
    axes = tuple(axis_map)
    if len(axes) != 3 or sorted(abs(a) for a in axes) != [1, 2, 3]:
        raise ValueError(f"magnetometer axis map {axes!r} is not a signed permutation of 1, 2, 3")
    m = np.zeros((3, 3), dtype=np.int64)
    for imu_axis, a in enumerate(axes):
        m[imu_axis, abs(a) - 1] = 1 if a > 0 else -1
    return m


@dataclass(frozen=True)
class Scales:
    """SI per count for one configuration, and the magnetometer → IMU axis matrix."""

    gyro_rad_s: float
    accel_m_s2: float
    mag_ut: float
    mag_matrix: IntArray


def scales(config: DeviceConfig) -> Scales:
    """Validate the configuration's sensor settings and derive the per-count scales."""
    if config.quat_format != QUAT_FORMAT_Q14:
        raise ValueError(f"quaternion format {config.quat_format} is not q14 (0)")
    return Scales(
        gyro_rad_s=math.radians(1.0 / gyro_lsb_per_dps(config.gyro_range_dps)),
        accel_m_s2=STANDARD_GRAVITY / accel_lsb_per_g(config.accel_range_g),
        mag_ut=UT_PER_GAUSS / mag_lsb_per_gauss(config.mag_gain_code),
        mag_matrix=mag_axis_matrix(config.mag_axis_map),
    )


# ------------------------------------------------------------------------ counts → SI

def _float(counts: ArrayLike) -> FloatArray:
    return np.asarray(counts, dtype=np.float64)


def gyro_rad_s(counts: ArrayLike, config: DeviceConfig) -> FloatArray:
    return _float(counts) * scales(config).gyro_rad_s


def accel_m_s2(counts: ArrayLike, config: DeviceConfig) -> FloatArray:
    return _float(counts) * scales(config).accel_m_s2


def delta_angle_rad(counts: ArrayLike) -> FloatArray:
    return _float(counts) * DELTA_ANGLE_LSB_RAD


def delta_velocity_m_s(counts: ArrayLike) -> FloatArray:
    return _float(counts) * DELTA_VELOCITY_LSB_M_S


def mag_xyz_from_xzy(counts_xzy: ArrayLike) -> IntArray:
    """Register order X, Z, Y → x, y, z (last axis)."""
    return np.asarray(counts_xzy, dtype=np.int64)[..., XZY_TO_XYZ]


def mag_ut_from_counts(counts_xzy: ArrayLike, config: DeviceConfig
                       ) -> tuple[FloatArray, BoolArray]:
    """Field in µT on the IMU's sensor axes, and validity (every axis within −2048 … 2047;
    −4096 is the overflow marker). Invalid rows are NaN."""
    xyz = mag_xyz_from_xzy(counts_xzy)
    valid = np.all((xyz >= MAG_MIN) & (xyz <= MAG_MAX), axis=-1)
    s = scales(config)
    field = np.asarray(xyz @ s.mag_matrix.T, dtype=np.float64) * s.mag_ut
    field[~valid] = np.nan
    return field, valid


def quat_from_q14(counts: ArrayLike) -> tuple[FloatArray, BoolArray]:
    """Unit quaternions [w, x, y, z] from q14 counts; rows of zero norm are NaN and invalid."""
    q = _float(counts) / QUAT_Q14_ONE
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    nonzero = norm[..., 0] > 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        unit: FloatArray = q / norm
    unit[~nonzero] = np.nan
    return unit, nonzero


# ------------------------------------------------------------------------ SI → counts

def counts_from_si(values: ArrayLike, lsb: float, *, lo: int = INT16_MIN, hi: int = INT16_MAX
                   ) -> tuple[IntArray, BoolArray]:
    """Round ``values / lsb`` to the nearest count and clip to ``lo … hi``, element-wise;
    also returns where the clip was needed (the sensor saturated). Non-finite input raises."""
    x = _float(values) / lsb
    if not np.all(np.isfinite(x)):
        raise ValueError("values must be finite")
    r = np.rint(x)
    saturated = (r < lo) | (r > hi)
    return np.clip(r, lo, hi).astype(np.int64), saturated


def _row_counts(values: ArrayLike, lsb: float) -> tuple[IntArray, BoolArray]:
    counts, sat = counts_from_si(values, lsb)
    return counts, np.any(sat, axis=-1)


def gyro_counts(gyr_rad_s: ArrayLike, config: DeviceConfig) -> tuple[IntArray, BoolArray]:
    """Gyro counts (…, 3) and per-row saturation (the status bit GYRO_SATURATED)."""
    return _row_counts(gyr_rad_s, scales(config).gyro_rad_s)


def accel_counts(acc_m_s2: ArrayLike, config: DeviceConfig) -> tuple[IntArray, BoolArray]:
    """Accel counts (…, 3) and per-row saturation (the status bit ACCEL_SATURATED)."""
    return _row_counts(acc_m_s2, scales(config).accel_m_s2)


def delta_angle_counts(rad: ArrayLike) -> tuple[IntArray, BoolArray]:
    """LIVE Δθ counts (…, 3) and per-row saturation of the ±1 rad format."""
    return _row_counts(rad, DELTA_ANGLE_LSB_RAD)


def delta_velocity_counts(m_s: ArrayLike) -> tuple[IntArray, BoolArray]:
    """LIVE Δv counts (…, 3) and per-row saturation of the ±8 m/s format."""
    return _row_counts(m_s, DELTA_VELOCITY_LSB_M_S)


def quat_q14_counts(quat: ArrayLike) -> IntArray:
    """q14 counts of unit quaternions [w, x, y, z] (normalised first)."""
    q = _float(quat)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return counts_from_si(q, 1.0 / QUAT_Q14_ONE)[0]


def mag_counts_xzy(field_ut_imu: ArrayLike, config: DeviceConfig
                   ) -> tuple[IntArray, BoolArray]:
    """What the HMC5883L registers read (X, Z, Y) for a field in µT on the IMU axes.

    Applies the inverse axis map, rounds to counts; an axis outside −2048 … 2047 reads −4096
    (overflow). Also returns per-row overflow (the status bit MAG_OVERFLOW).
    """
    s = scales(config)
    mag_xyz = _float(field_ut_imu) @ s.mag_matrix  # M is orthogonal: inverse = transpose
    counts, out_of_range = counts_from_si(mag_xyz, s.mag_ut, lo=MAG_MIN, hi=MAG_MAX)
    counts[out_of_range] = MAG_OVERFLOW
    return counts[..., XZY_TO_XYZ], np.any(out_of_range, axis=-1)


# ---------------------------------------------------------------- frames → arrays

@dataclass(frozen=True)
class ModuleSamples:
    """One module's samples over a run of frames, in SI units, one row per data frame.

    ``present``: the module's block is in the frame; ``ok``: present and no I²C read error.
    Rows that are not ok hold NaN and false flags. LIVE frames fill ``delta_angle_rad`` and
    ``delta_velocity_m_s``; RAW frames fill ``gyr_rad_s`` and ``acc_m_s2``; the other pair is
    None. ``mag_ut`` is on the IMU's sensor axes. Saturation is the device's status bit or a
    count at the int16 limit (the value is then only a bound).
    """

    module: int
    frame_type: FrameType
    time_s: FloatArray
    seq: IntArray
    present: BoolArray
    ok: BoolArray
    status: IntArray
    delta_angle_rad: FloatArray | None
    delta_velocity_m_s: FloatArray | None
    gyr_rad_s: FloatArray | None
    acc_m_s2: FloatArray | None
    mag_ut: FloatArray
    mag_fresh: BoolArray
    mag_valid: BoolArray
    quat: FloatArray
    quat_valid: BoolArray
    gyro_saturated: BoolArray
    accel_saturated: BoolArray

    def __len__(self) -> int:
        return int(self.time_s.shape[0])


_ZERO_ROW: Final = (0,) * 14


def _frame_type(frames: Sequence[DataFrame], config: DeviceConfig) -> FrameType:
    types = {f.frame_type for f in frames}
    if len(types) > 1:
        raise ValueError("frames mix LIVE and RAW; convert each stream on its own")
    return FrameType(types.pop()) if types else FrameType(config.stream_type)


def _gather(frames: Sequence[DataFrame], module: int) -> tuple[IntArray, BoolArray]:
    """(N, 14) wire values of ``module`` per frame (zeros where absent) and presence."""
    rows = []
    present = np.zeros(len(frames), dtype=bool)
    for k, f in enumerate(frames):
        b = f.modules.get(module)
        if b is None:
            rows.append(_ZERO_ROW)
        else:
            present[k] = True
            rows.append((*b.motion, *b.accel, *b.mag_xzy, *b.quat_q14, b.status))
    return np.array(rows, dtype=np.int64).reshape(len(frames), 14), present


def _at_limit(counts: IntArray) -> BoolArray:
    return np.any((counts <= INT16_MIN) | (counts >= INT16_MAX), axis=-1)


def module_arrays(frames: Sequence[Frame], module: int, config: DeviceConfig) -> ModuleSamples:
    """Vectorised conversion of one module over many frames (configuration frames skipped)."""
    if not 0 <= module < N_MODULES:
        raise ValueError(f"module index {module} is not 0 … {N_MODULES - 1}")
    data = [f for f in frames if isinstance(f, DataFrame)]
    ftype = _frame_type(data, config)
    s = scales(config)
    v, present = _gather(data, module)
    status = v[:, 13]
    ok = present & ((status & Status.READ_ERROR) == 0)
    motion, accel = v[:, 0:3].astype(np.float64), v[:, 3:6].astype(np.float64)
    motion[~ok] = np.nan
    accel[~ok] = np.nan
    mag, mag_in_range = mag_ut_from_counts(v[:, 6:9], config)
    mag_valid = ok & mag_in_range & ((status & Status.MAG_OVERFLOW) == 0)
    mag[~mag_valid] = np.nan
    quat, nonzero = quat_from_q14(v[:, 9:13])
    quat_valid = ok & nonzero & ((status & Status.DMP_VALID) != 0)
    quat[~quat_valid] = np.nan
    live = ftype is FrameType.LIVE
    time_us = [f.timestamp_us if f.time_unwrapped_us is None else f.time_unwrapped_us
               for f in data]
    seq = [f.seq if f.seq_unwrapped is None else f.seq_unwrapped for f in data]
    return ModuleSamples(
        module=module,
        frame_type=ftype,
        time_s=np.array(time_us, dtype=np.float64) * 1e-6,
        seq=np.array(seq, dtype=np.int64),
        present=present,
        ok=ok,
        status=status,
        delta_angle_rad=motion * DELTA_ANGLE_LSB_RAD if live else None,
        delta_velocity_m_s=accel * DELTA_VELOCITY_LSB_M_S if live else None,
        gyr_rad_s=None if live else motion * s.gyro_rad_s,
        acc_m_s2=None if live else accel * s.accel_m_s2,
        mag_ut=mag,
        mag_fresh=ok & ((status & Status.MAG_FRESH) != 0),
        mag_valid=mag_valid,
        quat=quat,
        quat_valid=quat_valid,
        gyro_saturated=ok & (((status & Status.GYRO_SATURATED) != 0) | _at_limit(v[:, 0:3])),
        accel_saturated=ok & (((status & Status.ACCEL_SATURATED) != 0) | _at_limit(v[:, 3:6])),
    )


def all_module_arrays(frames: Sequence[Frame], config: DeviceConfig
                      ) -> dict[int, ModuleSamples]:
    """:func:`module_arrays` for every module configured or present in any frame."""
    mask = config.module_mask
    for f in frames:
        if isinstance(f, DataFrame):
            mask |= f.module_mask
    return {m: module_arrays(frames, m, config) for m in range(N_MODULES) if mask >> m & 1}
